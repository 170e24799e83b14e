"""Bead thicknesses solved for a bead model whose rise is linear in the thickness (mm, mm³).

A rigid bead raises every column of its footprint by the same amount and a parabolic one by its profile
(:meth:`~jaxplan.layers.deposit.BeadStack.lay`): either way a segment's rise over a raster cell is its thickness
times a fixed weight (``W L w_c / (sum_c w_c x cell²)``), so the repaired surface is the bed plus ``A t`` for one
sparse matrix ``A`` (cells x waypoints, :func:`rise_matrix`). The sequential flow
(:func:`~jaxplan.layers.deposit.bead_heights`) sets each bead from what lies beneath it when it is laid, and
cannot take back a bead that an overlapping neighbour, laid later, makes too high; :func:`solve_beads` sets them
all together so that the stack of that bead's cross-section

* reaches the rebuilt skin over the wound (and adds nothing to the healthy skin around it), a column left below
  the skin counting ``UNDER`` times an excess (the cavity filled first) and any column more than ``CAP`` layer
  heights off it ``WALL`` times more beyond that (the worst cell, not only the mean square);
* under every layer's next layer, reaches the surface that layer is planned on (its waypoints' heights; a
  re-plan's ``level``), weighted ``MID``, so the nozzle of the next layer rides on what was laid;
* stays near the sequential flow's thicknesses (``PULL``: the answer unique where beads of several layers cover
  the same cells),

each bead between 0 and ``max_bead`` layer heights: a convex, piecewise quadratic objective, minimised by scipy's
L-BFGS-B from the flow's thicknesses.
"""

from __future__ import annotations

import numpy as np

#: weight of a final column's shortfall (below the skin) against an excess, per bead model: a rigid bead's box
#: cannot follow a curved bed across its footprint, so it is set to fill the deeper side (tuned on the murine
#: wounds at h = W = 1 mm: BENCHMARKS.md, issue 33, branch i33)
UNDER = {"parabolic": 6.0, "rigid": 12.0}
#: weight of the rows under the next layer (the layer surfaces) against the final rows (the skin)
MID = 0.5
#: a final column more than CAP layer heights off its target costs WALL times more beyond it
CAP = 0.6
WALL = 50.0
#: pull of each thickness to the sequential flow's (per unit of its column's norm)
PULL = 0.05


def rise_matrix(tp, grid, skin, width: float, feet: list, model: str, prof: list | None = None):
    """``A`` (scipy CSC, raster cells x waypoints): the rise (mm) a unit thickness of the bead on the segment into
    each waypoint gives each cell of its footprint, for ``model`` ``rigid`` or ``parabolic``
    (:func:`~jaxplan.layers.deposit.lay_path`); ``prof``: the parabolic profiles of ``feet``
    (:func:`~jaxplan.layers.deposit.profiles`), when known."""
    from scipy import sparse

    from .deposit import SWEPT, BeadStack, bead_frame, stroke_neighbours

    st = BeadStack(grid, skin, width)
    f, nf = bead_frame(st, tp)
    printed = tp.printed
    nrm = np.r_[nf[:1], nf[1:] + nf[:-1]]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    seg = np.r_[0.0, np.linalg.norm(np.diff(f, axis=0), axis=1)]
    a = grid.cell ** 2
    rows, cols, vals = [], [], []
    for i in np.flatnonzero(printed):
        cells = feet[i]
        if cells is None or len(cells) == 0 or seg[i] < 1e-9:
            continue
        if model == "parabolic" and prof is not None:
            w = prof[i]
        elif model == "parabolic":
            w = st.profile(cells, f[i - 1], f[i], nrm[i], *stroke_neighbours(f, printed, i, SWEPT), swept=SWEPT)
        else:
            w = np.ones(len(cells))
        rows.append(cells), cols.append(np.full(len(cells), i)), vals.append(width * seg[i] * w / (w.sum() * a))
    if not rows:
        return sparse.csc_matrix((grid.bed.size, len(tp)))
    return sparse.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(grid.bed.size, len(tp)))


def _layer_goals(tp, grid, skin, feet: list, level: dict | None) -> dict:
    """``{layer k: (cells, goal heights)}``: the cells under layer k + 1's footprints and the height (mm along the
    skin normal) layer k's stack should reach there: ``level[k]`` where given (a re-plan), else the mean frame
    height of the layer k + 1 waypoints whose segments cover the cell; never above the skin."""
    fz = skin.to_frame(tp.points)[:, 2]
    layers = sorted(int(k) for k in np.unique(tp.layer))
    out = {}
    size = grid.bed.size
    sk = grid.skin.ravel()
    for k, k1 in zip(layers, layers[1:]):
        idx = [i for i in np.flatnonzero((tp.layer == k1) & tp.printed) if feet[i] is not None and len(feet[i])]
        if not idx:
            continue
        cells = np.concatenate([feet[i] for i in idx])
        z = np.concatenate([np.full(len(feet[i]), 0.5 * (fz[i - 1] + fz[i])) for i in idx])
        s = np.bincount(cells, z, size)
        c = np.bincount(cells, None, size)
        on = np.flatnonzero(c > 0)
        goal = level[k][on] if level is not None and k in level else s[on] / c[on]
        out[k] = (on, np.minimum(goal, sk[on]))
    return out


def solve_beads(tp, grid, skin, h: float, width: float, feet: list, model: str, t0: np.ndarray,
                max_bead: float = 2.0, level: dict | None = None, start: np.ndarray | None = None,
                max_iter: int = 400, prof: list | None = None) -> np.ndarray:
    """Per waypoint of ``tp`` the bead thickness (mm) for ``model`` (``rigid`` or ``parabolic``; module doc), from
    the sequential flow's ``t0``. ``start``: the column tops the path is laid on (flat; default the raster's bed);
    ``level``: a re-plan's ``{layer k: tops after layer k}``; ``max_iter``: L-BFGS-B's iterations at most;
    ``prof``: the parabolic profiles of ``feet``, when known."""
    from scipy import sparse
    from scipy.optimize import minimize
    from threadpoolctl import threadpool_limits

    A = rise_matrix(tp, grid, skin, width, feet, model, prof)
    var = np.flatnonzero(np.diff(A.indptr) > 0)
    t = np.asarray(t0, float).copy()
    if len(var) == 0:
        return t
    A = A[:, var].tocsr()
    base = grid.bed.ravel() if start is None else np.asarray(start, float)
    sk = grid.skin.ravel()
    reach = np.flatnonzero(np.diff(A.indptr) > 0)
    final = np.union1d(np.flatnonzero(grid.inside.ravel()), reach)
    blocks, ys, ws = [A[final]], [np.maximum(sk[final], base[final]) - base[final]], [np.ones(len(final))]
    layer_of = tp.layer[var]
    for k, (cells, goal) in _layer_goals(tp, grid, skin, feet, level).items():
        blocks.append(A[cells] @ sparse.diags((layer_of <= k).astype(float)))
        ys.append(goal - base[cells])
        ws.append(np.full(len(cells), MID * MID))
    M = sparse.vstack(blocks).tocsr()
    MT = M.T.tocsr()
    y, w = np.concatenate(ys), np.concatenate(ws)
    n_final = len(final)
    norm2 = np.asarray(A.multiply(A).sum(axis=0)).ravel()
    t_max = max_bead * h
    x0 = np.clip(t[var], 0.0, t_max)
    lam = PULL * PULL * norm2

    cap, under = CAP * h, UNDER[model]

    def fun(x):
        r = M @ x - y
        wr = w * r
        rf = r[:n_final]
        wr[:n_final] *= np.where(rf < 0.0, under, 1.0)
        # beyond +-cap a column's deviation costs WALL times more: the worst cell, not only the mean square
        ex = np.clip(np.abs(rf) - cap, 0.0, None) * np.sign(rf)
        d = x - x0
        f = 0.5 * float(r @ wr + WALL * (ex @ ex) + d @ (lam * d))
        wr[:n_final] += WALL * ex
        return f, MT @ wr + lam * d

    with threadpool_limits(limits=1, user_api="blas"):  # small vectors: BLAS threads only contend
        sol = minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=[(0.0, t_max)] * len(var),
                       options=dict(maxiter=int(max_iter), ftol=1e-12, gtol=1e-9))
    t[var] = sol.x
    return t


#: the fit of the printed beads to a scan (:func:`fit_beads`): the flow factor (printed / planned thickness) is
#: taken as a field over the wound: it differs little between segments within ``FIT_RADIUS`` mm of each other
#: (weight ``FIT_SMOOTH`` against the scan, per unit of the mean diagonal), a ridge ``FIT_RIDGE`` keeps it unique
#: where no point sees a segment. A scan at 3 points/mm² sees about one point per segment of a layer and the layers
#: beneath only through the top: the field is what makes the fit determined (tuned on the murine loop's clog:
#: BENCHMARKS.md, issue 33, branch i33, item 2)
FIT_RADIUS = 0.8
FIT_SMOOTH = 0.1
FIT_RIDGE = 1e-3


def bilinear_matrix(grid, uv: np.ndarray):
    """``B`` (scipy CSR, points x raster cells): the bilinear interpolation of the raster's column values (at the
    cell centres ``gu``, ``gv``) at the frame points ``uv`` (mm), as ``RegularGridInterpolator``'s linear method;
    a row of zeros outside the centres' box."""
    from scipy import sparse

    nu, nv = grid.bed.shape
    fu = (uv[:, 0] - grid.gu[0]) / grid.cell
    fv = (uv[:, 1] - grid.gv[0]) / grid.cell
    ok = (fu >= 0) & (fu <= nu - 1) & (fv >= 0) & (fv <= nv - 1)
    i = np.clip(np.floor(fu).astype(int), 0, nu - 2)
    j = np.clip(np.floor(fv).astype(int), 0, nv - 2)
    a, b = fu - i, fv - j
    rows = np.repeat(np.flatnonzero(ok), 4)
    o = ok
    cols = np.c_[i[o] * nv + j[o], (i[o] + 1) * nv + j[o], i[o] * nv + j[o] + 1, (i[o] + 1) * nv + j[o] + 1].ravel()
    vals = np.c_[(1 - a[o]) * (1 - b[o]), a[o] * (1 - b[o]), (1 - a[o]) * b[o], a[o] * b[o]].ravel()
    return sparse.csr_matrix((vals, (rows, cols)), shape=(len(uv), grid.bed.size))


def fit_beads(A, B, resid: np.ndarray, t: np.ndarray, t_max: float, mid: np.ndarray) -> np.ndarray:
    """The change ``d`` (mm per waypoint) of the printed beads' thicknesses ``t`` that best explains a scan: the
    scan points' heights above the planned top (``resid``, mm) against ``B A d`` (``A``: :func:`rise_matrix`,
    ``B``: :func:`bilinear_matrix` of the points), ``d = t e`` with the flow factors' change ``e`` smooth over the
    segments' midpoints ``mid`` (frame ``uv``, mm; :data:`FIT_RADIUS`, :data:`FIT_SMOOTH`, :data:`FIT_RIDGE`):
    least squares, one sparse solve; ``t + d`` clipped to ``[0, t_max]``."""
    from scipy import sparse
    from scipy.sparse.linalg import spsolve
    from scipy.spatial import cKDTree

    d = np.zeros(len(t))
    G = (B @ A @ sparse.diags(np.asarray(t, float))).tocsc()
    var = np.flatnonzero(np.diff(A.tocsc().indptr) > 0)
    if len(var) == 0 or len(resid) == 0:
        return d
    G = G[:, var]
    pairs = cKDTree(mid[var]).query_pairs(FIT_RADIUS, output_type="ndarray")
    m = len(pairs)
    D = sparse.csr_matrix((np.r_[np.ones(m), -np.ones(m)], (np.r_[np.arange(m), np.arange(m)], pairs.T.ravel())),
                          shape=(m, len(var)))
    GTG, DTD = (G.T @ G).tocsc(), (D.T @ D).tocsc()
    scale = max(float(GTG.diagonal().mean()), 1e-12)
    N = GTG + FIT_SMOOTH * scale / max(float(DTD.diagonal().mean()), 1e-12) * DTD \
        + sparse.diags(np.full(len(var), FIT_RIDGE * scale))
    e = spsolve(N.tocsc(), G.T @ resid)
    d[var] = np.clip(t[var] * (1.0 + e), 0.0, t_max) - t[var]
    return d
