"""The model edits MuJoCo Warp needs, in one place, so the CPU engine can run the very same model.

MuJoCo Warp implements a subset of MuJoCo. Rather than let each task carry a GPU variant of its
XML, :func:`make_warp_compatible` edits the compiled ``MjModel`` in place and returns what it
changed, one line per change. The CPU engine runs the edited model too (``warp_model=True``),
which is how the oracle tests compare the two engines on identical physics. Anything that has no
nearest supported setting is left for :func:`mujoco_warp.put_model` to refuse; the backend turns
that refusal into an error naming the feature (see ``warp_backend.put_model_checked``).

This module imports no Warp: it runs wherever MuJoCo does.
"""

from __future__ import annotations

import mujoco

#: the solvers MuJoCo Warp implements (4.0 to 4.2) (``mujoco_warp.SolverType``: CG and Newton)
WARP_SOLVERS = (mujoco.mjtSolver.mjSOL_CG, mujoco.mjtSolver.mjSOL_NEWTON)


def make_warp_compatible(model: mujoco.MjModel) -> list[str]:
    """Edits ``model`` in place to the nearest settings MuJoCo Warp supports; returns the changes.

    Changes (each only where the model needs it):

    - ``opt.solver``: PGS -> Newton. MuJoCo Warp has no PGS solver (gymnasium's ``humanoid.xml``
      uses it). Newton is MuJoCo's default and what MuJoCo Playground uses for its Humanoid. Both
      solve the same convex problem (PGS the dual, Newton the primal), so the contact forces agree
      to the solvers' tolerance, not bit for bit; ``opt.iterations``/``ls_iterations`` are kept.

    Nothing else is changed: integrators (Euler, RK4, implicit, implicitfast), both friction cones,
    heightfields, meshes, equality constraints and tendons all run as they are.
    """
    changes: list[str] = []
    if model.opt.solver not in WARP_SOLVERS:
        old = mujoco.mjtSolver(model.opt.solver).name
        model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
        changes.append(f"opt.solver: {old} -> mjSOL_NEWTON (MuJoCo Warp has only CG and Newton)")
    return changes
