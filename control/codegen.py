"""Compile a CasADi function to C once and cache the shared library.

The cache key is a hash of the generated C source (plus compiler flags), so any change to the model, the OCP
or the horizon produces a new library and a stale one is never loaded. Cache directory:
``$AD_CACHE_DIR`` or ``~/.cache/agentic-diffusion/casadi``. A fresh clone needs no artefact: the first call
compiles (a few seconds), and if no C compiler works :func:`direct_call` returns None and the caller keeps the
CasADi virtual machine function (slower, same numbers).
"""

from __future__ import annotations

import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)

CFLAGS = ["-O2", "-fPIC", "-shared", "-fno-math-errno"]


def cache_dir() -> Path:
    root = os.environ.get("AD_CACHE_DIR")
    base = Path(root) if root else Path.home() / ".cache" / "agentic-diffusion"
    return base / "casadi"


def compiled_library(fn, *, compiler: str | None = None) -> Path | None:
    """The shared library of ``fn`` (compiled now, or from the cache), or None when no C compiler works."""
    import casadi as ca

    cc = compiler or os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        log.warning("no C compiler found; using the CasADi VM for %s", fn.name())
        return None
    with tempfile.TemporaryDirectory() as tmp:
        # generate(prefix) writes into the folder: no chdir, which is process-wide and raced by a second thread
        # compiling at the same time (two simulated drones in one process)
        cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
        cg.add(fn)
        cg.generate(tmp + os.sep)
        src = Path(tmp, f"{fn.name()}.c").read_text()
    key = hashlib.sha256((src + " ".join(CFLAGS) + platform.machine() + ca.__version__).encode()).hexdigest()[:16]
    out = cache_dir() / f"{fn.name()}_{key}.so"
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        c_file = out.with_name(f".{out.stem}.{os.getpid()}.c")  # per process: concurrent first runs are safe
        c_file.write_text(src)
        tmp_so = out.with_name(f".{out.name}.{os.getpid()}.tmp")
        log.info("compiling %s (%d kB of C) -> %s", fn.name(), len(src) // 1024, out)
        try:
            subprocess.run([cc, *CFLAGS, str(c_file), "-o", str(tmp_so), "-lm"], check=True,
                           capture_output=True, text=True, timeout=600)
            os.replace(tmp_so, out)  # atomic: concurrent processes never load a half-written file
        except (subprocess.SubprocessError, OSError) as exc:
            log.warning("compiling %s failed (%s); using the CasADi VM", fn.name(), exc)
            tmp_so.unlink(missing_ok=True)
            return None
        finally:
            c_file.unlink(missing_ok=True)
    return out


class DirectCall:
    """A compiled CasADi function of dense inputs and outputs called through ctypes on numpy buffers.

    ``casadi.external`` converts every numpy argument to a DM and every result back (tens of µs each); a
    function called thousands of times per simulated second (the plant's substep) is called here on the
    caller's float64 arrays instead: ``bind(outputs, inputs)`` once with preallocated buffers, then ``run()``
    evaluates on their current contents and writes the outputs in place. Built with :func:`direct_call`, which
    returns None when nothing compiles (the caller keeps the CasADi function).
    """

    def __init__(self, fn, lib: Path) -> None:
        import ctypes

        for k in range(fn.n_in()):
            if not fn.sparsity_in(k).is_dense():
                raise ValueError(f"{fn.name()}: input {k} is sparse; DirectCall takes dense arguments only")
        self._lib = ctypes.CDLL(str(lib))
        self._eval = getattr(self._lib, fn.name())
        c_real_p = ctypes.POINTER(ctypes.c_double)
        self._eval.argtypes = [ctypes.POINTER(c_real_p), ctypes.POINTER(c_real_p), ctypes.POINTER(ctypes.c_longlong),
                               c_real_p, ctypes.c_int]
        self._eval.restype = ctypes.c_int
        self._arg = (c_real_p * max(fn.sz_arg(), 1))()
        self._res = (c_real_p * max(fn.sz_res(), 1))()
        self._iw = (ctypes.c_longlong * max(fn.sz_iw(), 1))()
        self._w = (ctypes.c_double * max(fn.sz_w(), 1))()
        self._c_real_p = c_real_p
        self._fn = fn
        self.name = fn.name()

    def bind(self, outputs: list, inputs: list) -> None:
        """Point the call at these C-contiguous float64 arrays (the function's sizes, in its order); the caller
        keeps them alive and updates them in place."""
        import numpy as np

        sizes_in = [self._fn.numel_in(k) for k in range(self._fn.n_in())]
        sizes_out = [self._fn.numel_out(k) for k in range(self._fn.n_out())]
        for arrays, sizes, what in ((inputs, sizes_in, "inputs"), (outputs, sizes_out, "outputs")):
            if [a.size for a in arrays] != sizes or not all(
                    a.dtype == np.float64 and a.flags.c_contiguous for a in arrays):
                raise ValueError(f"{self.name}: {what} must be C-contiguous float64 arrays of sizes {sizes}")
        cast = self._c_real_p
        for k, a in enumerate(inputs):
            self._arg[k] = a.ctypes.data_as(cast)
        for k, a in enumerate(outputs):
            self._res[k] = a.ctypes.data_as(cast)
        self._bound = (outputs, inputs)

    def run(self) -> None:
        if self._eval(self._arg, self._res, self._iw, self._w, 0):
            raise RuntimeError(f"{self.name} failed")


def direct_call(fn):
    """:class:`DirectCall` of ``fn`` compiled, or None when no compiler works (the caller keeps ``fn``)."""
    lib = compiled_library(fn)
    return None if lib is None else DirectCall(fn, lib)
