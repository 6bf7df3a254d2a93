import casadi as ca
import numpy as np

from control.codegen import compiled


def test_compiled_function_matches_vm_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("AD_CACHE_DIR", str(tmp_path))
    x = ca.SX.sym("x", 3)
    fn = ca.Function("tiny_test_fn", [x], [ca.vertcat(ca.sin(x[0]) * x[1], ca.exp(x[2]))])
    cfn = compiled(fn)
    v = np.array([0.3, -1.2, 0.5])
    assert np.allclose(np.asarray(cfn(v)).ravel(), np.asarray(fn(v)).ravel())
    libs = list((tmp_path / "casadi").glob("tiny_test_fn_*.so"))
    if libs:  # a compiler was available: the library is cached and reused
        mtime = libs[0].stat().st_mtime_ns
        compiled(fn)
        assert libs[0].stat().st_mtime_ns == mtime
        assert not list((tmp_path / "casadi").glob(".*"))  # no temporary files left behind
