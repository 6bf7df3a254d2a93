import casadi as ca
import numpy as np
import pytest

from control.codegen import compiled_library


def test_compiled_function_matches_vm_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("AD_CACHE_DIR", str(tmp_path))
    x = ca.SX.sym("x", 3)
    fn = ca.Function("tiny_test_fn", [x], [ca.vertcat(ca.sin(x[0]) * x[1], ca.exp(x[2]))])
    lib = compiled_library(fn)
    if lib is None:  # no C compiler here: callers keep the CasADi function
        return
    cfn = ca.external(fn.name(), str(lib))
    v = np.array([0.3, -1.2, 0.5])
    assert np.allclose(np.asarray(cfn(v)).ravel(), np.asarray(fn(v)).ravel())
    libs = list((tmp_path / "casadi").glob("tiny_test_fn_*.so"))
    assert libs == [lib]  # cached under the source's hash, and reused
    mtime = lib.stat().st_mtime_ns
    assert compiled_library(fn) == lib and lib.stat().st_mtime_ns == mtime
    assert not list((tmp_path / "casadi").glob(".*"))  # no temporary files left behind


def test_direct_call_writes_the_compiled_result_into_bound_buffers(tmp_path, monkeypatch):
    from control.codegen import direct_call

    monkeypatch.setenv("AD_CACHE_DIR", str(tmp_path))
    x, h = ca.SX.sym("x", 3), ca.SX.sym("h")
    fn = ca.Function("tiny_direct_fn", [x, h], [ca.vertcat(ca.sin(x[0]) * x[1], ca.exp(x[2]) * h), ca.sumsqr(x)])
    call = direct_call(fn)
    if call is None:  # no C compiler here: the caller keeps the CasADi function
        return
    xb, hb, out1, out2 = np.array([0.3, -1.2, 0.5]), np.array([2.0]), np.zeros(2), np.zeros(1)
    call.bind([out1, out2], [xb, hb])
    for v in ([0.3, -1.2, 0.5], [-2.0, 0.7, 1.5]):
        xb[:] = v  # in place: the call reads the bound buffers' current contents
        call.run()
        want1, want2 = fn(xb, hb[0])
        assert np.allclose(out1, np.asarray(want1).ravel()) and np.allclose(out2, float(want2))
    with pytest.raises(ValueError, match="sizes"):
        call.bind([out1, out2], [np.zeros(4), hb])
