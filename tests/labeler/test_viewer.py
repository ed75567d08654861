"""The labeler's layout and colours, without a viewer: lanes and plots in one column on one linked time axis,
the belief plot only with beliefs, human lane names, and palettes that keep states and primitives apart."""

from __future__ import annotations

import rerun.blueprint as rrb

from nistbench.labeler.viewer import LABELS, PRELABEL, PRIMITIVE, blueprint, primitive_colors, state_colors


def _views(container):
    for item in getattr(container, "contents", None) or []:
        if isinstance(item, rrb.View):
            yield item
        else:
            yield from _views(item)


def _rgb_distance(a, b) -> float:
    return sum((x - y) ** 2 for x, y in zip(a, b)) ** 0.5


def test_states_and_primitives_share_no_colour(domain):
    states = state_colors(domain)
    assert len(set(states)) == len(states) == len(domain.states)
    named = dict(zip(domain.state_names, states))
    assert _rgb_distance(named["INSERTED"], named["FULLYINSERTED"]) > 60  # bluish green vs blue, not two greens
    prims = primitive_colors(["Prepare", "MakeContact", "Search", "Insert", "(none)"])
    assert len(set(prims)) == 5 and not set(prims) & set(states)
    assert min(_rgb_distance(p, s) for p in prims for s in states) > 40
    assert prims[-1] == (0xDD, 0xDD, 0xDD)  # "(none)": pale grey


def test_the_layout_shows_the_belief_plot_only_with_beliefs(domain):
    with_truth = list(_views(blueprint(domain, n_frames=431, annotator="alice", prelabel="truth").root_container))
    names = [v.name for v in with_truth]
    assert names == ["wrist camera", "labels (alice) | pre-label (truth) | primitive", "force (N)",
                     "velocity (m/s)", "position (m)"]
    model = list(_views(blueprint(domain, n_frames=431, prelabel="pred.nbm", beliefs=True).root_container))
    assert [v.name for v in model][-1] == "pre-label belief"
    scratch = list(_views(blueprint(domain, n_frames=431).root_container))
    assert scratch[1].name == "labels | primitive"


def test_lanes_and_plots_share_one_column_and_one_time_axis(domain):
    root = blueprint(domain, n_frames=431, prelabel="truth", beliefs=True).root_container
    camera, column = root.contents
    assert isinstance(camera, rrb.Spatial2DView) and isinstance(column, rrb.Vertical)
    lanes, *plots = column.contents
    assert isinstance(lanes, rrb.StateTimelineView) and all(isinstance(p, rrb.TimeSeriesView) for p in plots)
    assert {f"/{LABELS}", f"/{PRELABEL}", f"/{PRIMITIVE}"} <= {str(c) for c in _contents(lanes)}
    axes = [_axis(lanes, "TimeAxis")] + [_axis(p, "TimeAxis") for p in plots]
    assert all(a == axes[0] for a in axes) and "'TimeAxis:link', ['2']" in axes[0] and "'end': 430" in axes[0]  # 2: LinkToGlobal


def _contents(view):
    return [str(q) for q in view.contents] if isinstance(view.contents, list) else [str(view.contents)]


def _axis(view, name: str) -> str:
    """The view's time axis property, as text (the SDK keeps it as an archetype of arrow arrays)."""
    prop = view.properties[name]
    return repr([(d, [str(x) for x in b.as_arrow_array().to_pylist()]) for d, b in
                 ((b.component_descriptor().component, b) for b in prop.as_component_batches())])
