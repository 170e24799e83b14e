"""kernels.walk.roi_levels: the ROI's fit weights are continuous in the points' positions (issue 14's origami gap)."""

import jax.numpy as jnp
import numpy as np

from jaxplan.kernels import quadric as qd
from jaxplan.kernels import walk as wk


def _fit(loc, valid=None):
    loc = jnp.asarray(loc, jnp.float32)
    valid = jnp.ones(loc.shape[0], bool) if valid is None else jnp.asarray(valid)
    w, ok = wk.roi_levels(loc, jnp.sqrt(jnp.sum(loc * loc, axis=1)), valid, 1.0)
    return np.asarray(w), bool(ok), np.asarray(qd.fit(loc, w).coef)


def _grid():
    """20 points well inside the first level (length 1 step, half-width 0.25) on a sheet folded at
    x = 0.6 (a crease), in step units; none near an edge."""
    xs, ys = np.array([0.3, 0.4, 0.5, 0.6, 0.75]), np.array([-0.09, -0.03, 0.03, 0.09])
    return np.array([[x, y, 0.3 * max(x - 0.6, 0.0)] for x in xs for y in ys])


def test_a_point_crossing_the_roi_edge_moves_the_fit_continuously():
    """One point across the crease at the far edge of the ROI (x = 1 step): with a hard ROI it enters
    or leaves the fit whole and swings the quadric; its weight is 1/2 there and moves continuously."""
    base = _grid()
    edge = np.array([[1.0, 0.0, 0.5]])
    coefs = []
    for dx in (-1e-4, 1e-4):
        w, ok, c = _fit(np.concatenate([base, edge + [dx, 0.0, 0.0]]))
        assert ok and 0.49 < w[-1] < 0.51
        coefs.append(c)
    assert np.abs(coefs[0] - coefs[1]).max() < 1e-3
    # what the hard ROI did: the same point in (weight 1) or out (weight 0)
    loc = jnp.asarray(np.concatenate([base, edge]), jnp.float32)
    hard_in = np.asarray(qd.fit(loc, jnp.ones(len(loc))).coef)
    hard_out = np.asarray(qd.fit(loc, jnp.arange(len(loc)) < len(base)).coef)
    assert np.abs(hard_in - hard_out).max() > 0.04  # 40 times the bound above


def test_weights_are_the_paper_rule_away_from_every_edge():
    """Points clear of every level's edges: the weights are the hard rule's 0/1 mask (the smallest level
    holding PREFER_ROI points, one reaching REACH); a point one step beyond gets none."""
    loc = np.concatenate([_grid(), [[1.3, 0.0, 0.2], [3.0, 0.0, 0.0]]])
    valid = np.ones(len(loc), bool)
    valid[3] = False  # a padding slot
    w, ok, _ = _fit(loc, valid)
    assert ok
    assert np.all(w[valid & (loc[:, 0] < 1.0)] == 1.0)
    assert np.all(w[~valid | (loc[:, 0] > 1.0)] == 0.0)
    # too few points for any level: not ok
    _, ok, _ = _fit(loc[:4])
    assert not ok
