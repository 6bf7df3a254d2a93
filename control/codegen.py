"""Compile a CasADi function to C once and cache the shared library.

The cache key is a hash of the generated C source (plus compiler flags), so any change to the model, the OCP
or the horizon produces a new library and a stale one is never loaded. Cache directory:
``$AD_CACHE_DIR`` or ``~/.cache/agentic-diffusion/casadi``. A fresh clone needs no artefact: the first call
compiles (a few seconds), and if no C compiler works the CasADi virtual machine function is returned
unchanged (slower, same numbers).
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


def compiled(fn, *, compiler: str | None = None):
    """Return ``fn`` as a compiled ``casadi.external`` (from cache if present), or ``fn`` itself when
    compilation is impossible."""
    import casadi as ca

    cc = compiler or os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        log.warning("no C compiler found; using the CasADi VM for %s", fn.name())
        return fn
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
            cg.add(fn)
            cg.generate()
        finally:
            os.chdir(cwd)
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
            return fn
        finally:
            c_file.unlink(missing_ok=True)
    return ca.external(fn.name(), str(out))
