"""Rerun blueprints of the two deployments and of their comparison: a layout readable at a glance.

SWIM: what the camera saw and what the segmenter made of it, the virtual world with the VSP
anchors over the frames they were predicted from, the plan, then the open-loop commands, the
tendon lengths and the referee. Direct: the live camera, the policy's rectified view with its
anchors, its latency, the commands and the referee. Entities follow the dataflows' node ids
(``/<node>/<output>``); ``/referee`` is added by the trials harness after a run.
"""

from __future__ import annotations

from typing import Any


def _series(rrb, origin: str, name: str):
    return rrb.TimeSeriesView(origin=origin, name=name)


def _referee_view(rrb, p: str):
    """The true body shape over the camera window (metres, laid out as the camera shows the table):
    the trials harness's ``/referee/backbone``, or the twin node's ``/twin/truth`` in a plain run."""
    return rrb.Spatial2DView(origin=f"{p}/", name="true body shape (referee)",
                             contents=[f"{p}/referee/backbone", f"{p}/twin/truth"],
                             visual_bounds=rrb.VisualBounds2D(x_range=[-0.35, 0.35], y_range=[-0.525, 0.175]))


def _verdict_view(rrb, p: str):
    """The referee's verdict: appended by the trials harness, or published by the twin node at the end."""
    return rrb.Tabs(rrb.TextDocumentView(origin=f"{p}/twin/referee", name="referee (twin)"),
                    rrb.TextDocumentView(origin=f"{p}/referee/verdict", name="referee (trials)"))


def swim_views(rrb, prefix: str = "") -> list[Any]:
    p = prefix
    return [
        rrb.Vertical(
            rrb.Spatial2DView(origin=f"{p}/segmenter", name="first frame: segmentation",
                              contents=[f"{p}/segmenter/mask", f"{p}/segmenter/centroids"]),
            rrb.Tabs(  # anchors over the very frame they were predicted from; the rollout step by step
                rrb.Spatial2DView(origin=f"{p}/virtual_world", name="policy queries (virtual) + VSP anchors + target",
                                  contents=[f"{p}/virtual_world/query_frame", f"{p}/virtual_world/anchors",
                                            f"{p}/virtual_world/target"]),
                rrb.Spatial2DView(origin=f"{p}/virtual_world/frame", name="virtual world, every step"),
            ),
        ),
        rrb.Vertical(
            rrb.Spatial2DView(origin=f"{p}/camera/frame", name="camera (robot executing U)"),
            _referee_view(rrb, p),
        ),
        rrb.Vertical(
            _series(rrb, f"{p}/motors/executed", "torque sent [N m]"),
            _series(rrb, f"{p}/virtual_world/executed", "U in the virtual world [N m]"),
            _series(rrb, f"{p}/motors/tendons", "tendon lengths [m]"),
            rrb.Horizontal(rrb.TextDocumentView(origin=f"{p}/virtual_world/plan", name="plan"),
                           _verdict_view(rrb, p)),
        ),
    ]


def direct_views(rrb, prefix: str = "") -> list[Any]:
    p = prefix
    return [
        rrb.Vertical(
            rrb.Spatial2DView(origin=f"{p}/camera/frame", name="camera"),
            rrb.Spatial2DView(origin=f"{p}/policy", name="policy view + VSP anchors + target",
                              contents=[f"{p}/policy/view", f"{p}/policy/anchors", f"{p}/policy/target"]),
        ),
        rrb.Vertical(
            _referee_view(rrb, p),
            _series(rrb, f"{p}/policy/latency", "policy latency [ms]"),
        ),
        rrb.Vertical(
            _series(rrb, f"{p}/motors/executed", "torque sent [N m]"),
            _series(rrb, f"{p}/motors/tendons", "tendon lengths [m]"),
            _verdict_view(rrb, p),
        ),
    ]


def swim_blueprint():
    """The SWIM recording's layout (``recording: {blueprint: swim_deploy.blueprints:swim_blueprint}``)."""
    return deployment_blueprint("swim")


def direct_blueprint():
    """The direct recording's layout (``recording: {blueprint: swim_deploy.blueprints:direct_blueprint}``)."""
    return deployment_blueprint("direct")


def deployment_blueprint(kind: str):
    """The blueprint of one deployment's recording (``kind``: swim | direct)."""
    import rerun.blueprint as rrb

    views = swim_views(rrb) if kind == "swim" else direct_views(rrb)
    return rrb.Blueprint(rrb.Horizontal(*views), rrb.TimePanel(state="collapsed"), collapse_panels=True)


def comparison_blueprint(kinds: dict[str, str], timeline: str | None = None):
    """Two runs side by side (``prefix -> kind``), each in its own column group; ``timeline``
    (e.g. ``trial_time``, both runs from 0) is the one the time panel starts on."""
    import rerun.blueprint as rrb

    cols = []
    for prefix, kind in kinds.items():
        views = swim_views(rrb, "/" + prefix) if kind == "swim" else direct_views(rrb, "/" + prefix)
        cols.append(rrb.Vertical(rrb.Horizontal(*views), name=prefix))
    parts = [rrb.Horizontal(*cols)]
    if timeline:
        parts.append(rrb.TimePanel(timeline=timeline, state="collapsed"))
    return rrb.Blueprint(*parts, collapse_panels=True)
