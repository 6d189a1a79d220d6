"""The paper's ten environments: their physics back-ends, cameras and rendering revisions.

Camera choices (the paper is silent; chosen so the agent is clearly visible at the table's
resolution for a whole episode, checked in ``docs/gallery.png``):

* ``ip`` / ``idp``: side view centred on the pole (1.6 / 2.4 m wide), poles rendered 0.07 m
  thick; the headlight is raised (gymnasium's models are nearly black without shadows).
* ``re2`` / ``re3``: our own top-down camera over the 0.5 m arena, the target a red ball.
* ``pend``: side view of the 1 m circle the pole sweeps; the pole is thickened for rendering
  only (visual radius 0.045 m instead of 0.02: a 0.02 m pole is under one pixel at 32 px).
* ``cs``: side view that follows the cart, 2.5 m wide, as D3IL's environment code renders it
  (the pole fills 40 % of the width, the pendulum's share; docs/design.md, "D3IL's renderings");
  pole thickened for rendering (0.08 m). Revision 2: until then a fixed 3.8 m view, on which
  pend-to-cs's learned reward paid swinging above balancing (docs/notes/2026-12-18-stability-study.md, "D3IL's view").
* ``acrobot``: side view of the 4 m circle both links sweep; links thickened (0.09 m).
* ``cheetah`` / ``walker`` / ``hopper``: a *fixed* distant side camera (it never tracks the
  agent, so forward progress is visible as motion across the frame), covering the distance
  an expert covers in a 200-step episode (10 / 12 / 6.5 m); limbs rendered 0.1 m thick.
"""
from __future__ import annotations

from collections.abc import Mapping

from .backends import Camera, DMCBackend, GymBackend, ReacherBackend, forward_speed, horizontal_velocity
from .specs import check_env_id

__all__ = ["make_backend", "RENDER_REVISIONS", "render_revision", "changed_renderings"]


def _side(x, z, span, elevation=-8.0):
    """A fixed side camera centred on (x, 0, z) whose horizontal field of view is ``span`` m."""
    # mujoco's default fovy is 45 deg: the visible width at distance d is 2 d tan(22.5 deg).
    return Camera(lookat=(x, 0.0, z), distance=span / 0.8284, azimuth=90.0, elevation=elevation)


def _thick_body(radius):
    """Render every capsule of the body (not the ground) with ``radius``: limbs read at 64 px."""
    def radii(model):
        import mujoco

        return {model.geom(i).name: radius for i in range(model.ngeom)
                if model.geom_type[i] == mujoco.mjtGeom.mjGEOM_CAPSULE}
    return radii


_BUILDERS = {
    "ip": lambda: GymBackend("InvertedPendulum-v4", _side(0.0, 0.3, 1.6, -5.0), visual_radii={"cpole": 0.07}),
    "idp": lambda: GymBackend("InvertedDoublePendulum-v4", _side(0.0, 0.55, 2.4, -5.0),
                              visual_radii={"cpole": 0.07, "cpole2": 0.07}),
    "re2": lambda: ReacherBackend(2),
    "re3": lambda: ReacherBackend(3),
    "pend": lambda: DMCBackend("pendulum", "swingup", _side(0.0, 0.6, 1.35, 0.0),
                               visual_radii={"pole": 0.045}),
    # D3IL's view: dm_control's camera 4 m away, cropped to the central 48 of 64 px = 3 m away uncropped
    "cs": lambda: DMCBackend("cartpole", "swingup", Camera(lookat=(0.0, 0.0, 1.0), distance=3.0, track_body="cart"),
                             visual_radii={"pole_1": 0.08}),
    "acrobot": lambda: DMCBackend("acrobot", "swingup", _side(0.0, 2.0, 4.6, 0.0),
                                  visual_radii={"upper_arm": 0.09, "lower_arm": 0.09}),
    "cheetah": lambda: DMCBackend("cheetah", "run", _side(4.0, 0.6, 10.0), reward=forward_speed,
                                  visual_radii=_thick_body(0.1)),
    "walker": lambda: DMCBackend("walker", "run", _side(5.0, 0.9, 12.0), reward=horizontal_velocity,
                                 visual_radii=_thick_body(0.1)),
    "hopper": lambda: DMCBackend("hopper", "hop", _side(2.5, 0.7, 6.5), reward=forward_speed,
                                 visual_radii=_thick_body(0.08)),
}


#: rendering revision of a paper env, raised when what it renders changes: its datasets get a new
#: name and manifest key (so older ones are rebuilt, never overwritten) and a run made under an
#: older revision refuses to resume (its B^TL holds the old frames)
RENDER_REVISIONS = {"cs": 2}


def render_revision(env_id: str) -> int:
    """:data:`RENDER_REVISIONS` of a paper env (1 if never changed); 1 for a registered env, whose
    description already names what it renders."""
    return RENDER_REVISIONS.get(check_env_id(env_id), 1)


def changed_renderings(seen: Mapping[str, int], env_ids) -> dict[str, int]:
    """Of ``env_ids``, those that render differently today than ``seen`` records (a run's
    ``render_revisions``; an env it lacks: revision 1), each with the revision it saw."""
    return {e: seen.get(e, 1) for e in dict.fromkeys(env_ids) if seen.get(e, 1) != RENDER_REVISIONS.get(e, 1)}


def make_backend(env_id: str):
    """The physics back-end of ``env_id`` (no TorchRL wrapping)."""
    return _BUILDERS[check_env_id(env_id)]()
