"""The nominal model from MuJoCo, for compiled code: M(q), M(q) v, M(q)^-1 v, the bias
c(q, dq) + g(q) and the tips' positions and Jacobians of any robot, from MuJoCo's own C
functions called by address on a nominal MjModel and MjData (the robot built with the
controllers' `nominal.*` numbers; dar_mujoco.robot.nominal builds one).

The arms' joints are a consecutive block of qpos and of the dofs (the plants check it), and the
payload is a tree of its own: with the grasp welds off (a nominal model never switches them on)
the arms' block of M, of the bias and of the Jacobians is the arms' alone. Each function writes
the arm state into the nominal MjData, runs only the stages it needs (mj_kinematics and
mj_comPos, then mj_crb for M, mj_comVel for the bias) and reads the arms' block: it allocates
nothing (its scratch is the caller's `work`, NOMINAL_WORK(nv) floats) and can run at every
control step, with one MjData per simulation (what a batch's threads need). `Nominal` holds the
integers a call needs: the functions' addresses, the model, the data, where the arms sit.
"""

from __future__ import annotations

import ctypes
from collections import namedtuple

from llvmlite import ir
from numba import carray, types
from numba.extending import intrinsic

from . import native
from .arm import jit

FUNCTIONS = (
    "mj_kinematics", "mj_comPos", "mj_crb", "mj_factorM", "mj_solveM", "mj_comVel", "mj_rne", "mj_jacSite",
    "mj_fullM", "mj_mulM",
)  # fmt: skip
#: addresses of the MuJoCo functions the nominal model calls (None without the C library)
ADDRESSES: tuple[int, ...] | None = (
    None
    if native.LIB is None
    else tuple(ctypes.cast(getattr(native.LIB, name), ctypes.c_void_p).value for name in FUNCTIONS)
)

# The integers a call takes (one tuple): the functions' addresses (FUNCTIONS' order), the MjModel
# and MjData, the addresses of the arms' first qpos and qvel entries, the arms' first dof, their
# joint count n, the model's nv, and the tips' site ids.
Nominal = namedtuple(
    "Nominal", [*(f[3:] for f in FUNCTIONS), "model", "data", "qpos", "qvel", "dof", "n", "nv", "tips"]
)


def nominal_work(nv: int) -> int:
    """Floats of scratch a nominal call needs: two nv vectors and a 3 x nv Jacobian."""
    return 5 * nv


def _caller(kinds: str):
    """An intrinsic calling void f(...) at an integer address with len(kinds) integer
    arguments, each passed as kinds says: 'p' a pointer (the integer an address), 'i' a C int."""

    def typer(typingctx, function, *args):
        if len(args) != len(kinds):
            return None
        sig = types.void(types.intp, *(types.intp for _ in kinds))

        def codegen(context, builder, signature, values):
            ptr, c_int = ir.IntType(8).as_pointer(), ir.IntType(32)
            fn_type = ir.FunctionType(ir.VoidType(), [ptr if k == "p" else c_int for k in kinds])
            fn = builder.inttoptr(values[0], fn_type.as_pointer())
            cast = [
                builder.inttoptr(v, ptr) if k == "p" else builder.trunc(v, c_int)
                for k, v in zip(kinds, values[1:], strict=True)
            ]
            builder.call(fn, cast)
            return context.get_dummy_value()

        return sig, codegen

    names = ", ".join(f"a{k}" for k in range(len(kinds)))
    source = (
        f"def call_{kinds}(typingctx, function, {names}):\n    return typer(typingctx, function, {names})\n"
    )
    scope = {"typer": typer}
    exec(source, scope)  # an intrinsic's arguments are its function's own: one function per arity
    return intrinsic(scope[f"call_{kinds}"])


_pp, _ppp, _pppp = _caller("pp"), _caller("ppp"), _caller("pppp")
_ppip, _ppppi = _caller("ppip"), _caller("ppppi")


@jit
def _address(a):
    return a.ctypes.data


@jit
def _position(nom, q):
    """The arms at q (the payload where the data has it), positions and the composite frames."""
    qpos = carray(native.f64_at(nom.qpos), (nom.n,))
    for j in range(nom.n):
        qpos[j] = q[j]
    _pp(nom.kinematics, nom.model, nom.data)
    _pp(nom.comPos, nom.model, nom.data)


@jit
def _spread(nom, v, x):
    """x (nv,) = v in the arms' dofs, zero elsewhere."""
    x[:] = 0.0
    for j in range(nom.n):
        x[nom.dof + j] = v[j]


@jit
def mass_times(nom, q, v, work, out):
    """out = M(q) v over the arms (v, out: (n,))."""
    _position(nom, q)
    _pp(nom.crb, nom.model, nom.data)
    x, y = work[: nom.nv], work[nom.nv : 2 * nom.nv]
    _spread(nom, v, x)
    _pppp(nom.mulM, nom.model, nom.data, _address(y), _address(x))
    for j in range(nom.n):
        out[j] = y[nom.dof + j]


@jit
def mass_solve(nom, q, v, work, out):
    """out = M(q)^-1 v over the arms (the payload's tree apart)."""
    _position(nom, q)
    _pp(nom.crb, nom.model, nom.data)
    _pp(nom.factorM, nom.model, nom.data)
    x, y = work[: nom.nv], work[nom.nv : 2 * nom.nv]
    _spread(nom, v, y)
    _ppppi(nom.solveM, nom.model, nom.data, _address(x), _address(y), 1)
    for j in range(nom.n):
        out[j] = x[nom.dof + j]


@jit
def mass_matrix(nom, q, work, out):
    """out (n, n) = M(q), the arms' block (work: at least nv * nv floats here)."""
    _position(nom, q)
    _pp(nom.crb, nom.model, nom.data)
    full = work[: nom.nv * nom.nv]
    _ppp(nom.fullM, nom.model, nom.data, _address(full))
    for a in range(nom.n):
        for b in range(nom.n):
            out[a, b] = full[(nom.dof + a) * nom.nv + nom.dof + b]


@jit
def bias(nom, q, dq, work, out):
    """out = c(q, dq) + g(q), the arms' bias forces (MuJoCo's qfrc_bias: Coriolis, centrifugal
    and gravity; the joints' damping is apart), N m."""
    _position(nom, q)
    qvel = carray(native.f64_at(nom.qvel), (nom.n,))
    for j in range(nom.n):
        qvel[j] = dq[j]
    _pp(nom.comVel, nom.model, nom.data)
    result = work[: nom.nv]
    _ppip(nom.rne, nom.model, nom.data, 0, _address(result))
    for j in range(nom.n):
        out[j] = result[nom.dof + j]


@jit
def tip_jacobians(nom, q, work, out):
    """out (tips * 3, n) = d(tip positions)/dq over the arms: the tips' rows x, y, z in order."""
    _position(nom, q)
    jac = work[: 3 * nom.nv]
    for t in range(len(nom.tips)):
        _ppppi(nom.jacSite, nom.model, nom.data, _address(jac), 0, nom.tips[t])
        for r in range(3):
            for j in range(nom.n):
                out[3 * t + r, j] = jac[r * nom.nv + nom.dof + j]
