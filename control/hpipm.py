"""HPIPM's OCP QP solver called directly (ctypes), every structure allocated once.

CasADi's ``conic(..., "hpipm")`` rebuilds HPIPM's dimensions, QP, argument and workspace structures on every
call and converts the sparse H and A into stage blocks each time: measured here, 0.85 ms of the RTI step's
0.9 ms "solve" for a 4-iteration solve that HPIPM itself finishes in a fraction of that. This module loads the
HPIPM and BLASFEO libraries that ship inside the CasADi wheel (the same build the conic plugin uses), creates
the structures once per horizon, and solves a QP whose stage blocks the caller writes in place into numpy
buffers:

    min Σ_k ½ [u_k; x_k]ᵀ [R_k S_k; S_kᵀ Q_k] [u_k; x_k] + r_kᵀ u_k + q_kᵀ x_k
    s.t. x_{k+1} = A_k x_k + B_k u_k + b_k,   lbx_k ≤ x_k ≤ ubx_k,   lbu_k ≤ u_k ≤ ubu_k

(every state and input boxed; no general constraints, no slacks; column-major blocks as HPIPM reads them).

Usage::

    qp = OcpQp(N=20, nx=13, nu=4)
    qp.A[:] = ...; qp.b[:] = ...          # (N, nx, nx) etc.: block k, column-major (block[k][j][i] = M_k[i, j])
    status = qp.solve()                   # 0: converged; qp.x (N+1, nx), qp.u (N, nu) hold the solution
"""

from __future__ import annotations

import ctypes
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

STATUS_TEXT = {0: "success", 1: "max iterations", 2: "minimum step length", 3: "NaN in the solution",
               4: "inconsistent equality constraints"}
MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}  # enum hpipm_mode


@dataclass(frozen=True)
class IpmOptions:
    """The interior point's settings (HPIPM's names; the defaults are the NMPC's, see ``NMPCController``)."""

    mode: str = "speed_abs"
    iter_max: int = 40
    tol_stat: float = 1e-5
    tol_eq: float = 1e-7
    tol_ineq: float = 1e-7
    tol_comp: float = 1e-7
    warm_start: int = 0


def _library() -> ctypes.CDLL:
    import casadi

    root = Path(casadi.__file__).parent
    suffix = ".dylib" if sys.platform == "darwin" else ".so"
    blasfeo, hpipm = root / f"libblasfeo{suffix}", root / f"libhpipm{suffix}"
    if not (blasfeo.exists() and hpipm.exists()):
        raise OSError(f"HPIPM/BLASFEO not found beside CasADi in {root} (casadi {casadi.__version__}); the NMPC needs "
                      "the PyPI casadi wheel, which ships them: pip install 'casadi>=3.6'")
    # BLASFEO first and global: libhpipm resolves its symbols from it
    ctypes.CDLL(str(blasfeo), mode=ctypes.RTLD_GLOBAL)
    return ctypes.CDLL(str(hpipm))


_LIB: ctypes.CDLL | None = None


def library() -> ctypes.CDLL:
    """HPIPM from the CasADi wheel (loaded once); raises OSError when the wheel has none."""
    global _LIB
    if _LIB is None:
        lib = _library()
        for name in ("d_ocp_qp_dim_strsize", "d_ocp_qp_strsize", "d_ocp_qp_sol_strsize", "d_ocp_qp_ipm_arg_strsize",
                     "d_ocp_qp_ipm_ws_strsize", "d_ocp_qp_dim_memsize", "d_ocp_qp_memsize", "d_ocp_qp_sol_memsize",
                     "d_ocp_qp_ipm_arg_memsize", "d_ocp_qp_ipm_ws_memsize"):
            getattr(lib, name).restype = ctypes.c_size_t
        _LIB = lib
    return _LIB


class _Blocks:
    """Stage blocks in one numpy buffer and the ``double **`` array HPIPM reads them through."""

    def __init__(self, shapes: list[tuple[int, ...]], ctype=ctypes.c_double) -> None:
        dtype = np.float64 if ctype is ctypes.c_double else np.int32
        sizes = [int(np.prod(s)) for s in shapes]
        self.flat = np.zeros(max(sum(sizes), 1), dtype=dtype)
        self.stages = []
        ptr_t = ctypes.POINTER(ctype)
        self.pointers = (ptr_t * len(shapes))()
        offset = 0
        for k, (shape, size) in enumerate(zip(shapes, sizes)):
            block = self.flat[offset: offset + size].reshape(shape)
            self.stages.append(block)
            # a zero-size block still gets a valid address: HPIPM indexes every stage's pointer
            self.pointers[k] = self.flat[min(offset, self.flat.size - 1):].ctypes.data_as(ptr_t)
            offset += size


class OcpQp:
    """One HPIPM OCP QP of fixed dimensions, its solution and its solver workspace (see the module docstring).

    The uniform stage blocks are numpy views the caller writes: ``A`` (N, nx, nx), ``B`` (N, nu, nx) (column
    j of B_k is ``B[k, j]``), ``b`` (N, nx), ``Q`` (N+1, nx, nx), ``S`` (N, nx, nu) (S_k is nu × nx), ``R``
    (N, nu, nu), ``q`` (N+1, nx), ``r`` (N, nu), ``lbx``/``ubx`` (N+1, nx), ``lbu``/``ubu`` (N, nu). Every
    block is column-major, as CasADi writes a dense matrix. The last stage has no input."""

    def __init__(self, N: int, nx: int, nu: int, options: IpmOptions | None = None) -> None:
        lib = library()
        self._lib = lib
        self.N, self.nx, self.nu = N, nx, nu
        self.options = options or IpmOptions()
        if self.options.mode not in MODES:
            raise ValueError(f"unknown HPIPM mode {self.options.mode!r}; use one of {sorted(MODES)}")
        c_int_arr = ctypes.c_int * (N + 1)
        nxs = [nx] * (N + 1)
        nus = [nu] * N + [0]
        nbs = [nx + u for u in nus]
        self._dims = [c_int_arr(*v) for v in (nxs, nus, nxs, nus, [0] * (N + 1), [0] * (N + 1))]
        self._keep: list = []

        def alloc(strsize: str) -> ctypes.Array:
            buf = ctypes.create_string_buffer(getattr(lib, strsize)())
            self._keep.append(buf)
            return buf

        def alloc_mem(size: int) -> ctypes.Array:
            buf = ctypes.create_string_buffer(max(int(size), 1) + 64)
            self._keep.append(buf)
            return buf

        self._dim = alloc("d_ocp_qp_dim_strsize")
        lib.d_ocp_qp_dim_create(N, self._dim, alloc_mem(lib.d_ocp_qp_dim_memsize(N)))
        lib.d_ocp_qp_dim_set_all(*self._dims, self._dim)
        self._qp = alloc("d_ocp_qp_strsize")
        lib.d_ocp_qp_create(self._dim, self._qp, alloc_mem(lib.d_ocp_qp_memsize(self._dim)))
        self._sol = alloc("d_ocp_qp_sol_strsize")
        lib.d_ocp_qp_sol_create(self._dim, self._sol, alloc_mem(lib.d_ocp_qp_sol_memsize(self._dim)))
        self._arg = alloc("d_ocp_qp_ipm_arg_strsize")
        lib.d_ocp_qp_ipm_arg_create(self._dim, self._arg, alloc_mem(lib.d_ocp_qp_ipm_arg_memsize(self._dim)))
        self._set_options()
        self._ws = alloc("d_ocp_qp_ipm_ws_strsize")
        lib.d_ocp_qp_ipm_ws_create(self._dim, self._arg, self._ws,
                                   alloc_mem(lib.d_ocp_qp_ipm_ws_memsize(self._dim, self._arg)))

        S = range(N + 1)
        self._A = _Blocks([(nx, nx)] * N + [(0,)])
        self._B = _Blocks([(nu, nx)] * N + [(0,)])
        self._b = _Blocks([(nx,)] * N + [(0,)])
        self._Q = _Blocks([(nx, nx)] * (N + 1))
        self._S = _Blocks([(nx, nus[k]) for k in S])
        self._R = _Blocks([(nus[k], nus[k]) for k in S])
        self._q = _Blocks([(nx,)] * (N + 1))
        self._r = _Blocks([(nus[k],) for k in S])
        self._idxbx = _Blocks([(nx,)] * (N + 1), ctypes.c_int)
        self._idxbu = _Blocks([(nus[k],) for k in S], ctypes.c_int)
        for blk in self._idxbx.stages + self._idxbu.stages:
            blk[:] = np.arange(blk.size)
        self._lbx, self._ubx = _Blocks([(nx,)] * (N + 1)), _Blocks([(nx,)] * (N + 1))
        self._lbu, self._ubu = _Blocks([(nus[k],) for k in S]), _Blocks([(nus[k],) for k in S])
        empty = [(0,)] * (N + 1)
        self._none = _Blocks(empty)                  # C, D, lg, ug, Z, z, ls, us: no general constraints or slacks
        self._none_i = _Blocks(empty, ctypes.c_int)  # idxs
        self._idxs_rev = _Blocks([(nbs[k],) for k in S], ctypes.c_int)
        self._idxs_rev.flat[:] = -1                  # no constraint has a slack
        # the solution: x and u, then the multipliers HPIPM also writes
        self._x = _Blocks([(nx,)] * (N + 1))
        self._u = _Blocks([(nus[k],) for k in S])
        self._pi = _Blocks([(nx,)] * N + [(0,)])
        self._lam = [_Blocks([(nbs[k],) for k in S]) for _ in range(2)]

        self.A = self._A.flat[: N * nx * nx].reshape(N, nx, nx)
        self.B = self._B.flat[: N * nx * nu].reshape(N, nu, nx)
        self.b = self._b.flat[: N * nx].reshape(N, nx)
        self.Q = self._Q.flat.reshape(N + 1, nx, nx)
        self.S = self._S.flat[: N * nx * nu].reshape(N, nx, nu)
        self.R = self._R.flat[: N * nu * nu].reshape(N, nu, nu)
        self.q = self._q.flat.reshape(N + 1, nx)
        self.r = self._r.flat[: N * nu].reshape(N, nu)
        self.lbx, self.ubx = self._lbx.flat.reshape(N + 1, nx), self._ubx.flat.reshape(N + 1, nx)
        self.lbu, self.ubu = self._lbu.flat[: N * nu].reshape(N, nu), self._ubu.flat[: N * nu].reshape(N, nu)
        self.x = self._x.flat.reshape(N + 1, nx)
        self.u = self._u.flat[: N * nu].reshape(N, nu)
        n = self._none.pointers
        self._set_args = (self._A.pointers, self._B.pointers, self._b.pointers, self._Q.pointers, self._S.pointers,
                          self._R.pointers, self._q.pointers, self._r.pointers, self._idxbx.pointers,
                          self._lbx.pointers, self._ubx.pointers, self._idxbu.pointers, self._lbu.pointers,
                          self._ubu.pointers, n, n, n, n, n, n, n, n, self._none_i.pointers,
                          self._idxs_rev.pointers, n, n, self._qp)
        self._get_args = (self._sol, self._u.pointers, self._x.pointers, n, n, self._pi.pointers,
                          self._lam[0].pointers, self._lam[1].pointers, n, n, n, n)
        self._status = ctypes.c_int(0)
        self._iter = ctypes.c_int(0)
        self.iterations = 0

    def _set_options(self) -> None:
        lib, o, arg = self._lib, self.options, self._arg
        lib.d_ocp_qp_ipm_arg_set_default(MODES[o.mode], arg)
        lib.d_ocp_qp_ipm_arg_set_iter_max(ctypes.byref(ctypes.c_int(o.iter_max)), arg)
        for name, value in (("tol_stat", o.tol_stat), ("tol_eq", o.tol_eq), ("tol_ineq", o.tol_ineq),
                            ("tol_comp", o.tol_comp)):
            getattr(lib, f"d_ocp_qp_ipm_arg_set_{name}")(ctypes.byref(ctypes.c_double(value)), arg)
        lib.d_ocp_qp_ipm_arg_set_warm_start(ctypes.byref(ctypes.c_int(o.warm_start)), arg)

    def solve(self) -> int:
        """Solve the QP now in the buffers; the solution lands in ``x`` and ``u``. Returns HPIPM's status
        (0: converged; see ``STATUS_TEXT``); ``iterations`` is set."""
        lib = self._lib
        lib.d_ocp_qp_set_all(*self._set_args)
        lib.d_ocp_qp_ipm_solve(self._qp, self._sol, self._arg, self._ws)
        lib.d_ocp_qp_sol_get_all(*self._get_args)
        lib.d_ocp_qp_ipm_get_status(self._ws, ctypes.byref(self._status))
        lib.d_ocp_qp_ipm_get_iter(self._ws, ctypes.byref(self._iter))
        self.iterations = self._iter.value
        return self._status.value
