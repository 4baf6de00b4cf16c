"""The physics boundary: the one place that steps the simulator (DESIGN section 3).

Primitives and tasks never call MJX directly: they hold a ``PhysicsState`` and call ``step``
(model, physics state, controls, number of substeps -> physics state) and ``forward`` (after
writing positions). A MuJoCo C backend (``mujoco.batch`` supports per-sim ``eq_active`` and
``eq_data``) can later sit behind these two functions without touching their callers.

The suction welds' relative poses are per-env state (captured at activation), but MuJoCo keeps
them in the model (``eq_data``); ``PhysicsState`` therefore carries its own ``eq_data`` and the
boundary swaps it into the model for the step.
"""
from __future__ import annotations

import hclm_jax  # noqa: F401  (XLA:CPU deadlock guard)
import jax
import jax.numpy as jnp
from flax import struct
from mujoco import mjx


@struct.dataclass
class PhysicsState:
    """Simulator state of one world.

    Attributes:
      data: MJX data (qpos [nq], qvel [nv], eq_active [neq], mocap_pos [nmocap, 3], ...).
      eq_data: [neq, 11+] equality data; rows of the suction welds hold the captured relative
        pose (MuJoCo layout: anchor [0:3], relpos [3:6], relquat [6:10], torquescale [10]).
    """

    data: mjx.Data
    eq_data: jax.Array


def init(model: mjx.Model) -> PhysicsState:
    """Physics state at the model's reference configuration (no step taken)."""
    return PhysicsState(data=mjx.make_data(model), eq_data=jnp.asarray(model.eq_data))


def _with_eq(model: mjx.Model, state: PhysicsState) -> mjx.Model:
    return model.replace(eq_data=state.eq_data) if model.neq else model


def forward(model: mjx.Model, state: PhysicsState) -> PhysicsState:
    """Recompute derived quantities (poses, contacts) after positions were written."""
    return state.replace(data=mjx.forward(_with_eq(model, state), state.data))


def step(model: mjx.Model, state: PhysicsState, ctrl: jax.Array, n_substeps: int) -> PhysicsState:
    """Advance ``n_substeps`` physics steps holding the actuator controls ``ctrl`` [nu]."""
    m = _with_eq(model, state)
    data = state.data.replace(ctrl=ctrl)

    def body(d, _):
        return mjx.step(m, d), None

    data, _ = jax.lax.scan(body, data, None, length=n_substeps)
    return state.replace(data=data)


def contacts(state: PhysicsState) -> tuple[jax.Array, jax.Array]:
    """Candidate contacts of the last collision pass: geom pairs [C, 2] int32, distances [C].

    MJX keeps a fixed number of candidates; a pair is touching where its distance is <= 0
    (plus a small tolerance the caller chooses).
    """
    c = state.data._impl.contact
    return c.geom, c.dist
