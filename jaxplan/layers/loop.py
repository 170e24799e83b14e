"""The closed loop of a volumetric fill (mm, mm³, degrees): a print simulated from a plan, and the remaining
layers re-planned from a scan taken after layer K.

:func:`load_plan` reads what ``jaxplan fill`` wrote (``summary.json``, ``wound_k.csv``, ``skin.ply``) and the
pre-op scan named in its ``summary.json``; the wounds and their skin are found again exactly as the fill did
(the same settings), each wound's deposition raster (:func:`~jaxplan.layers.deposit.wound_grid`) is built and
the plan is replayed with its own bead model, giving the column tops the plan predicts at the start of
every layer.

:func:`simulate` prints layers 1..K on the raster of every wound (levelled, rigid or parabolic beads,
:func:`~jaxplan.layers.deposit.lay_path`), each segment's material scaled by the flow (and by the clog's
flow inside its disc of the plan frame's ``x, y``), raises the scan's points in the wound to the deposit's
top, moves the patient rigidly (rotations about the x, y, then z axes through the scan's centroid, then the
translation), adds scanner noise along the normals and thins the points to the given density.

:func:`replan` registers the scan to the pre-op scan's healthy skin (:func:`~jaxplan.layers.compare.register`:
the wounds and their deposit left out), interpolates the measured top over each wound's raster (linear in
the skin frame, as the bed is) and compares it with the plan's prediction after layer K (the deviation map,
its mean and maximum, the volume missing and in excess; for a parabolic ink the printed beads' flows are first
fitted to the scan, :func:`fitted_rise`, so that between the scan's points the surface is the bead model's).
The remaining layers K+1.. keep their planned passes: layer K+1's waypoints are set onto the measured
surface (moved along the skin normal by the deviation under them), and every bead's thickness is flowed again on the measured surface
(:func:`~jaxplan.layers.deposit.bead_heights` with the plan's predicted tops as targets: a column under
layer j+1 is filled to the height the plan predicted after layer j, the last layer's up to the rebuilt
skin, so a low region gets thicker beads, a high one thinner or none, up to ``max_bead`` h; a parabolic or
rigid plan's beads then solved together for its model, :mod:`jaxplan.layers.solve`), and spots
still lower than the touch-up tolerance get touch-up strokes (:func:`~jaxplan.layers.touchup.touch_up`).
The predicted final repair is given with and without the re-plan (the original layers and flows laid on
the measured surface). Everything is returned, and written, in the new scan's frame.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..cloud import PointCloud, surface_density
from ..errors import JaxplanError
from ..toolpath import ToolPath
from .config import LayersConfig
from .deposit import Raster, lay_path, profiles, segment_footprints, wound_grid

BEADS = ("levelled", "rigid", "parabolic")
#: the bead models whose printed flows :func:`measured_tops` fits to the scan (:func:`fitted_rise`). A rigid bead's
#: rise is linear too, and the fit measures its deposit closer (murine wound 1's clog: 0.35 mm off the truth in the
#: worst cell, against 0.61 mm), but its loop ended no better (max 1.18 against 1.14 mm: the rigid box's edge, not
#: the measurement, limits it; BENCHMARKS.md, issue 33, branch i33, item 2)
FITTED = ("parabolic",)


@dataclass(eq=False)
class PlanWound:
    """One planned wound of a :class:`Plan`: its :class:`~jaxplan.layers.depth.VolumeWound`, deposition
    raster, tool path (plan frame), number of layers and the plan's predicted tops (flat per cell) at the
    start of every layer (``before[k]``) and at the end (``final``)."""

    index: int
    wound: object
    grid: Raster
    toolpath: ToolPath
    n_layers: int
    before: dict
    final: np.ndarray
    after: int | None = None  # the layer a scan is measured after (set by replan)
    feet: list | None = None  # the footprints of the tool path's segments on the raster
    preop: tuple | None = None  # the pre-op surface over the raster's box: (interpolator, tree, heights)
    rise: dict = field(default_factory=dict)  # {K: (rise matrix, thicknesses, segment midpoints) of layers <= K}

    def predicted_after(self, k: int) -> np.ndarray:
        """The plan's predicted column tops once layer ``k`` is printed (flat, mm along the skin normal)."""
        return self.before[k + 1] if k + 1 in self.before else self.final


@dataclass(eq=False)
class Plan:
    """A ``jaxplan fill`` plan ready for :func:`simulate` and :func:`replan` (:func:`load_plan`)."""

    cloud: PointCloud
    config: LayersConfig
    wounds: dict
    skin: PointCloud
    healthy: np.ndarray
    folder: Path | None = None
    bead: str = "levelled"
    #: the registration's work on the pre-op scan's healthy skin, kept for the next re-plan (compare.register)
    reg_cache: dict = field(default_factory=dict)


def _lay(pw: PlanWound, tp: ToolPath, bead: np.ndarray, model: str, width: float, top=None, record=False,
         feet=None):
    return lay_path(pw.grid, pw.wound.skin, tp, width, bead, levelled=model == "levelled", record=record,
                    parabolic=model == "parabolic", top=top, feet=feet)


def _plan_wound(cloud, w, tp, cfg, model: str) -> PlanWound:
    width = float(cfg.width)
    grid = wound_grid(cloud.points, w, width, cfg.cell or width / 8.0)
    if tp.bead_height is None:
        raise JaxplanError(f"wound {w.index}'s tool path has no bead_height column (not a jaxplan fill output)")
    pw = PlanWound(int(w.index), w, grid, tp, int(tp.layer.max()), {}, grid.bed.ravel())
    pw.feet = segment_footprints(grid, w.skin, width, tp)
    laid = _lay(pw, tp, tp.bead_height, model, width, record=True, feet=pw.feet)
    pw.before, pw.final = laid.before, laid.top
    return pw


def plan_from_result(cloud: PointCloud, result) -> Plan:
    """A :class:`Plan` from :func:`~jaxplan.layers.plan.plan_layers`'s ``result`` on ``cloud`` (in process)."""
    cloud = cloud.with_normals()
    cfg = result.config
    wounds = {wl.wound.index: _plan_wound(cloud, wl.wound, wl.toolpath, cfg, cfg.bead)
              for wl in result.wounds if wl.skipped is None}
    healthy = np.ones(len(cloud.points), bool)
    for wl in result.wounds:
        healthy[wl.wound.idx] = False
    return Plan(cloud, cfg, wounds, result.skin, healthy, bead=cfg.bead)


def load_plan(plan_dir, preop=None) -> Plan:
    """Read the folder ``jaxplan fill`` wrote and its pre-op scan (``preop``, default the ``scan`` named in
    its ``summary.json``); one-line :class:`JaxplanError` when it is not such a folder."""
    from dataclasses import fields

    from ..cli.args import check_millimetres
    from ..io import load_cloud
    from ..toolpath import read_toolpath
    from .plan import wounds_of

    d = Path(plan_dir)
    what = f"plan folder {plan_dir}"
    if not d.is_dir():
        raise JaxplanError(f"{what} is not a folder (give the --out folder of jaxplan fill)")
    try:
        summary = json.loads((d / "summary.json").read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        raise JaxplanError(f"{what} is not a jaxplan fill output (no readable summary.json)") from None
    if not isinstance(summary, dict) or not all(k in summary for k in ("wounds", "settings", "scan")):
        raise JaxplanError(f"{what} is not a jaxplan fill output (its summary.json lacks wounds/settings/scan)")
    names = {f.name for f in fields(LayersConfig)}
    settings = summary["settings"]
    if not isinstance(settings, dict) or set(settings) - names:
        raise JaxplanError(f"{what}: summary.json's settings are not jaxplan fill's")
    cfg = LayersConfig(**settings)  # checked when built
    scan = Path(preop) if preop is not None else Path(str(summary["scan"]))
    if preop is None and not scan.is_file() and not scan.is_absolute():
        # a relative path is the one fill was given in its working folder: try beside and above the plan too
        scan = next((c for c in (d / scan, d.parent / scan, d / scan.name) if c.is_file()), scan)
    if not scan.is_file():
        raise JaxplanError(f"{what}: its pre-op scan {scan} (summary.json 'scan') is not found; give it with "
                           "--preop FILE")
    cloud = load_cloud(scan)
    check_millimetres(cloud.points, f"pre-op scan {scan}")
    cloud = cloud.with_normals()
    planned = [r for r in summary["wounds"] if isinstance(r, dict) and not r.get("skipped")]
    if not planned or not (d / "skin.ply").is_file():
        raise JaxplanError(f"{what} is not a jaxplan fill output (no planned wound, or no skin.ply)")
    found = {w.index: w for w in wounds_of(cloud, summary.get("labels"), cfg, [])}
    wounds = {}
    for r in planned:
        k = int(r["wound"])
        csv = d / f"wound_{k}.csv"
        if k not in found or not csv.is_file():
            raise JaxplanError(f"{what}: wound {k} of summary.json has no wound_{k}.csv or is not found in the "
                               f"pre-op scan {scan} again")
        wounds[k] = _plan_wound(cloud, found[k], read_toolpath(csv), cfg, cfg.bead)
    healthy = np.ones(len(cloud.points), bool)
    for w in found.values():
        healthy[w.idx] = False
    return Plan(cloud, cfg, wounds, load_cloud(d / "skin.ply"), healthy, d, cfg.bead)


# ----------------------------------------------------------------------------- simulate
def rigid_motion(move, centre) -> np.ndarray:
    """4x4 of ``move = (tx, ty, tz, rx, ry, rz)`` (mm, degrees): rotations about x, then y, then z through
    ``centre``, then the translation."""
    from scipy.spatial.transform import Rotation

    tx, ty, tz, rx, ry, rz = (float(v) for v in move)
    R = Rotation.from_euler("xyz", [rx, ry, rz], degrees=True).as_matrix()  # extrinsic: Rz @ Ry @ Rx
    c = np.asarray(centre, float)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = c - R @ c + np.array([tx, ty, tz])
    return T


@dataclass(eq=False)
class Simulation:
    """What :func:`simulate` printed: the ``scan`` (moved, noisy), the motion ``T`` (4x4 plan -> scan), the
    true column tops per wound (``tops[k]``, flat, plan frame) and the settings."""

    scan: PointCloud
    T: np.ndarray
    tops: dict
    info: dict = field(default_factory=dict)


def flow_factors(tp: ToolPath, flow: float = 1.0, clog=None) -> np.ndarray:
    """Per waypoint: the fraction of the planned material the nozzle gives on the segment into it: ``flow``,
    times the clog's ``F`` where the segment ends inside the clog's disc ``(X, Y, R, F)`` (plan frame x, y)."""
    f = np.full(len(tp), float(flow))
    if clog is not None:
        x, y, r, F = (float(v) for v in clog)
        f[np.hypot(tp.points[:, 0] - x, tp.points[:, 1] - y) <= r] *= F
    return f


def print_layers(plan: Plan, tops: dict, tp_by_wound: dict, T_patient: np.ndarray | None = None,
                 bead: str = "levelled", flow: float = 1.0, clog=None) -> dict:
    """Print ``tp_by_wound[k]`` (robot frame) on the patient whose plan-frame column tops are ``tops[k]``
    (flat; default the bed) and who lies moved by ``T_patient`` (plan -> robot frame; default not moved):
    the new tops per wound. The clog's disc is in the robot frame's x, y."""
    out = dict(tops)
    width = float(plan.config.width)
    for k, tp in tp_by_wound.items():
        pw = plan.wounds[k]
        fac = flow_factors(tp, flow, clog)
        local = tp if T_patient is None else tp.transformed(np.linalg.inv(T_patient))
        out[k] = _lay(pw, local, tp.bead_height * fac, bead, width, top=tops.get(k)).top
    return out


def layers_upto(tp: ToolPath, k: int, after: bool = False) -> ToolPath | None:
    """The waypoints of layers ``<= k`` (``after``: ``> k``) of ``tp``, strokes numbered from 0; None if none."""
    sel = tp.layer > k if after else tp.layer <= k
    if not sel.any():
        return None
    st = tp.stroke[sel]
    stroke = np.cumsum(np.r_[True, st[1:] != st[:-1]]) - 1
    return ToolPath(tp.points[sel], tp.normals[sel], tp.layer[sel], tp.pass_id[sel], stroke.astype(tp.stroke.dtype),
                    dict(tp.meta), None if tp.material is None else tp.material[sel],
                    None if tp.bead_height is None else tp.bead_height[sel])


def _interp_tops(pw: PlanWound, top: np.ndarray, uv: np.ndarray) -> np.ndarray:
    from scipy.interpolate import RegularGridInterpolator

    g = pw.grid
    f = RegularGridInterpolator((g.gu, g.gv), top.reshape(g.bed.shape), bounds_error=False, fill_value=np.nan)
    return f(uv)


def scan_of(plan: Plan, tops: dict, T: np.ndarray, noise: float = 0.0, density: float | None = None,
            seed: int = 0) -> PointCloud:
    """The scan a structured-light scanner sees: the pre-op scan's points raised to the deposit's top where
    beads lie (``tops``), moved by ``T`` (plan -> scan), noise ``noise`` mm along the normals, thinned to
    ``density`` points/mm² (default the pre-op scan's)."""
    rng = np.random.default_rng(seed)
    P = plan.cloud.points.copy()
    N = plan.cloud.normals.copy()
    for k, top in tops.items():
        pw = plan.wounds[k]
        sk = pw.wound.skin
        f = sk.to_frame(P)
        g = pw.grid
        box = ((f[:, 0] >= g.gu[0]) & (f[:, 0] <= g.gu[-1]) & (f[:, 1] >= g.gv[0]) & (f[:, 1] <= g.gv[-1]))
        idx = np.flatnonzero(box)
        t = _interp_tops(pw, top, f[idx, :2])
        b = _interp_tops(pw, g.bed.ravel(), f[idx, :2])
        up = np.isfinite(t) & (t > b + 1e-6) & (t > f[idx, 2])
        j = idx[up]
        f[j, 2] = t[up]
        P[j] = sk.to_world(f[j])
        N[j] = sk.n0
    if density is not None:
        have = surface_density(plan.cloud.points)
        if not np.isfinite(density) or density <= 0 or density > 1.05 * have:
            raise JaxplanError(f"--density {density:g} points/mm² must be positive and at most the pre-op scan's "
                               f"{have:.3g}")
        keep = rng.random(len(P)) < density / have
        P, N = P[keep], N[keep]
    if noise:
        P = P + N * rng.normal(0.0, float(noise), (len(P), 1))
    R, t = T[:3, :3], T[:3, 3]
    return PointCloud(P @ R.T + t)


def simulate(plan: Plan, layers: int, bead: str = "levelled", flow: float = 1.0, clog=None, move=None,
             noise: float = 0.0, density: float | None = None, seed: int = 0) -> Simulation:
    """Print layers 1..``layers`` of every wound of ``plan`` and scan the patient (module doc)."""
    if bead not in BEADS:
        raise JaxplanError(f"--bead must be one of {', '.join(BEADS)}, got {bead!r}")
    top_layers = max(pw.n_layers for pw in plan.wounds.values())
    if not 1 <= int(layers) <= top_layers:
        raise JaxplanError(f"--layers 1-{layers} is outside the plan's layers (1-{top_layers})")
    if not np.isfinite(flow) or flow < 0:
        raise JaxplanError(f"--flow must be >= 0, got {flow}")
    if clog is not None and (len(clog) != 4 or not np.all(np.isfinite(clog)) or clog[2] <= 0 or clog[3] < 0):
        raise JaxplanError("--clog must be X,Y,R,F with R > 0 mm and F >= 0")
    if not np.isfinite(noise) or noise < 0:
        raise JaxplanError(f"--noise must be >= 0 mm, got {noise}")
    T = np.eye(4) if move is None else rigid_motion(move, plan.cloud.points.mean(axis=0))
    parts = {k: layers_upto(pw.toolpath, int(layers)) for k, pw in plan.wounds.items()}
    tops = print_layers(plan, {}, {k: tp for k, tp in parts.items() if tp is not None}, None, bead, flow, clog)
    scan = scan_of(plan, tops, T, noise, density, seed)
    info = dict(layers=[1, int(layers)], bead=bead, flow=flow, clog=None if clog is None else list(clog),
                move=None if move is None else list(move), noise_mm=noise, density=density, seed=seed,
                matrix=T.tolist())
    return Simulation(scan, T, tops, info)


# ----------------------------------------------------------------------------- measure, re-plan
def fitted_rise(pw: PlanWound, K: int, uv: np.ndarray, resid: np.ndarray, model: str, width: float,
                t_max: float) -> np.ndarray:
    """The change of the column tops (flat, mm) that the beads of layers 1..``K`` printed with the thicknesses
    best fitting the scan give: the scan points at ``uv`` (skin frame) lie ``resid`` mm above the plan's predicted
    top; the rise of a rigid or parabolic bead is linear in its thickness (:func:`~jaxplan.layers.solve.rise_matrix`
    of the plan's footprints), so the thicknesses are fitted by least squares
    (:func:`~jaxplan.layers.solve.fit_beads`) and the top they lay is the model's, bead edges and all."""
    from .solve import bilinear_matrix, fit_beads, rise_matrix

    if K not in pw.rise:
        sel = np.flatnonzero(pw.toolpath.layer <= K)
        tp = layers_upto(pw.toolpath, K)
        feet = [pw.feet[i] for i in sel]
        prof = profiles(pw.grid, pw.wound.skin, width, tp, feet) if model == "parabolic" else None
        f = pw.wound.skin.to_frame(tp.points)[:, :2]
        pw.rise[K] = (rise_matrix(tp, pw.grid, pw.wound.skin, width, feet, model, prof).tocsr(),
                      np.asarray(tp.bead_height, float), np.r_[f[:1], 0.5 * (f[1:] + f[:-1])])
    A, t, mid = pw.rise[K]
    d = fit_beads(A, bilinear_matrix(pw.grid, uv), resid, t, t_max, mid)
    return A @ d


def measured_tops(pw: PlanWound, points: np.ndarray, bed_points: np.ndarray, model: str = "levelled",
                  width: float = 1.0, t_max: float = 2.0) -> np.ndarray:
    """The measured surface over ``pw``'s raster (flat, mm along the skin normal) from the registered scan
    ``points`` (plan frame): each scan point's height minus the height the plan predicts a scanner sees there
    (the predicted top where beads lie, bilinear on the raster; elsewhere the pre-op surface ``bed_points``,
    linear in the skin frame), interpolated linearly over the raster (nearest outside the points' hull) and
    added to the prediction. Comparing like with like, a scan's sampling of walls and bead edges is no
    deviation. A ``model`` in :data:`FITTED` (bead ``width``, thickness at most ``t_max``, mm) first fits
    the printed beads' thicknesses to the scan (:func:`fitted_rise`) and takes the top they lay as the
    prediction: between the scan's points (0.3-0.6 mm apart) the surface is the bead model's, not a linear
    interpolation across a clogged region's sharp rim."""
    from scipy.spatial import cKDTree

    from .._interp import linear

    g, sk = pw.grid, pw.wound.skin
    m = 2.0 * float(g.cell) + 2.0

    def near(f):
        return f[(f[:, 0] >= g.gu[0] - m) & (f[:, 0] <= g.gu[-1] + m) & (f[:, 1] >= g.gv[0] - m)
                 & (f[:, 1] <= g.gv[-1] + m)]

    f = near(sk.to_frame(points))
    if len(f) < 10:
        raise JaxplanError(f"the scan does not cover wound {pw.index} (fewer than 10 points over it)")
    if pw.preop is None:  # kept: a second re-plan of the same plan reuses the triangulation
        from scipy.interpolate import LinearNDInterpolator
        from scipy.spatial import ConvexHull

        b = near(sk.to_frame(bed_points))
        pw.preop = (LinearNDInterpolator(b[:, :2], b[:, 2]), cKDTree(b[:, :2]), b[:, 2],
                    ConvexHull(b[:, :2]).equations, 1e-6 * max(1.0, float(np.abs(b[:, :2]).max())))
    pred = pw.predicted_after(pw.after) if pw.after is not None else pw.final
    top = _interp_tops(pw, pred, f[:, :2])
    bed = _interp_tops(pw, g.bed.ravel(), f[:, :2])
    interp, tree, zb, eq, tol = pw.preop
    # as jaxplan._interp.linear: only queries inside the hull reach qhull's search, on one BLAS thread
    pre = np.full(len(f), np.nan)
    ins = np.flatnonzero((f[:, :2] @ eq[:, :2].T + eq[:, 2]).max(axis=1) <= tol)
    with _one_blas_thread():  # the kept controller (a new one scans the loaded libraries again)
        pre[ins] = interp(f[ins, :2])
    out = ~np.isfinite(pre)  # outside the pre-op points' hull: the nearest one's height
    pre[out] = zb[tree.query(f[out, :2])[1]]
    laid = np.isfinite(top) & (top > bed + 1e-6) & (top > pre)
    if model in FITTED and pw.after is not None and laid.any():
        pred = pred + fitted_rise(pw, pw.after, f[laid, :2], f[laid, 2] - top[laid], model, width, t_max)
        top = _interp_tops(pw, pred, f[:, :2])
        laid = np.isfinite(top) & (top > bed + 1e-6) & (top > pre)
    expect = np.where(laid, top, pre)
    dev = f[:, 2] - expect
    ok = np.isfinite(dev)
    U, V = np.meshgrid(g.gu, g.gv, indexing="ij")
    q = np.c_[U.ravel(), V.ravel()]
    nn = cKDTree(f[ok, :2]).query(q)[1]
    return pred + linear(f[ok, :2], dev[ok], q, nearest=nn)


def repair_figures(pw: PlanWound, top: np.ndarray) -> dict:
    """Filled fraction, overfill and ``|top - skin|`` (mean, max) over the wound of flat column ``top``s."""
    g = pw.grid
    a = g.cell * g.cell
    top = top.reshape(g.bed.shape)
    sk, bed, inside = g.skin, g.bed, g.inside
    vol = float((np.clip(sk - bed, 0.0, None) * inside).sum() * a)
    filled = float((np.clip(np.minimum(top, sk) - bed, 0.0, None) * inside).sum() * a)
    over = float((np.clip(top - np.maximum(sk, bed), 0.0, None) * inside).sum() * a)
    dev = (top - sk)[inside]
    return dict(filled_fraction=filled / vol if vol > 0 else None, overfill_volume_mm3=over,
                mean=float(np.abs(dev).mean()), max=float(np.abs(dev).max()), signed_mean=float(dev.mean()))


@dataclass(eq=False)
class WoundReplan:
    """One wound's re-plan (:func:`replan`): the remaining path in the scan's frame (None when nothing is left),
    the measured and predicted tops (plan frame, flat) and the JSON ``metrics``."""

    index: int
    toolpath: ToolPath | None
    measured: np.ndarray
    predicted: np.ndarray
    final: np.ndarray | None
    metrics: dict


@dataclass(eq=False)
class ReplanResult:
    """:func:`replan`'s answer: the registration (``T``: 4x4 plan -> scan, and its figures), the wounds, the
    rebuilt skin moved into the scan's frame."""

    T: np.ndarray
    registration: dict
    wounds: list
    skin: PointCloud
    time_s: float


def _reseat(tp: ToolPath, pw: PlanWound, delta: np.ndarray, layer: int) -> ToolPath:
    """``tp`` with layer ``layer``'s waypoints moved along the skin normal by ``delta`` (flat per cell) under them."""
    g = pw.grid
    sel = tp.layer == layer
    uv = pw.wound.skin.to_frame(tp.points[sel])[:, :2]
    ij = np.clip(np.floor((uv - g.lo) / g.cell).astype(int), 0, np.array(g.bed.shape) - 1)
    d = delta.reshape(g.bed.shape)[ij[:, 0], ij[:, 1]]
    P = tp.points.copy()
    P[sel] += d[:, None] * pw.wound.skin.n0
    return ToolPath(P, tp.normals, tp.layer, tp.pass_id, tp.stroke, tp.meta, tp.material, tp.bead_height)


def _refoot(tp: ToolPath, feet: list, pw: PlanWound, width: float, layer: int) -> list:
    """``feet`` (the footprints of ``tp``'s segments before :func:`_reseat`) with those of layer ``layer``'s
    segments computed again (:func:`~jaxplan.layers.deposit.segment_footprints`)."""
    sel = np.flatnonzero(tp.layer == layer)
    fresh = segment_footprints(pw.grid, pw.wound.skin, width, tp, only=sel)
    return [fresh[i] if tp.layer[i] == layer else f for i, f in enumerate(feet)]


def _replan_wound(plan: Plan, pw: PlanWound, S: np.ndarray, K: int, Tinv: np.ndarray) -> WoundReplan:
    from .plan import unreachable_cells as _unreachable
    from .touchup import touch_up

    t0 = time.perf_counter()
    cfg = plan.config
    h, width = float(cfg.layer_height), float(cfg.width)
    g = pw.grid
    pw.after = K
    meas = measured_tops(pw, S, plan.cloud.points, plan.bead, width, float(cfg.max_bead) * h)
    pred = pw.predicted_after(K)
    inside = g.inside.ravel()
    dev = (meas - pred)[inside]
    a = g.cell * g.cell
    deposited = dict(mean=float(np.abs(dev).mean()), max=float(np.abs(dev).max()), signed_mean=float(dev.mean()),
                     missing_volume_mm3=float(np.clip(-dev, 0, None).sum() * a),
                     excess_volume_mm3=float(np.clip(dev, 0, None).sum() * a))
    # the bead width and layer height as the fill's wound_k.json gives them: robot export reads the bead width
    # (E = W x bead_height x length) and the layer lift from the JSON beside the CSV
    m = dict(wound=pw.index, after_layer=K, n_layers=pw.n_layers, layer_height=h, width=width, bead=plan.bead,
             deposited=deposited)
    rest = layers_upto(pw.toolpath, K, after=True)
    rest_feet = [pw.feet[i] for i in np.flatnonzero(pw.toolpath.layer > K)]
    if rest is None:
        m.update(remaining_layers=[], predicted_final_deviation_mm=None, time_s=time.perf_counter() - t0)
        return WoundReplan(pw.index, None, meas, pred, None, m)
    g2 = Raster(g.gu, g.gv, meas.reshape(g.bed.shape), g.skin, g.inside, g.lo, g.cell)
    tp = _reseat(rest, pw, meas - pred, K + 1)
    level = {j: pw.before[j + 1] for j in range(K + 1, pw.n_layers) if j + 1 in pw.before}
    rounds = int(cfg.touch_up_rounds)
    tp, bead, tu, feet = touch_up(tp, g2, pw.wound.skin, h, width, float(cfg.step_over or width),
                               float(cfg.max_bead), tol=float(cfg.touch_up_tol) * h, rounds=rounds,
                               wall=_unreachable(plan.cloud, pw.wound, g, tp, width), level=level,
                               # layer K + 1's segments moved along the normal by the deviation under them: their
                               # footprints and (parabolic) profiles follow the tilt that gives them
                               feet=_refoot(tp, rest_feet, pw, width, K + 1), model=plan.bead, edge=cfg.edge())
    tp = ToolPath(tp.points, tp.normals, tp.layer, tp.pass_id, tp.stroke,
                  {**tp.meta, "source": f"jaxplan replan, wound {pw.index} after layer {K}", "bead_width": width,
                   "layer_height": h}, tp.material, bead)
    kw = dict(levelled=plan.bead == "levelled", parabolic=plan.bead == "parabolic")

    def prof(path, fe):  # a parabolic bead's profiles, every segment at once
        return profiles(g2, pw.wound.skin, width, path, fe) if plan.bead == "parabolic" else None

    final = (tu.top if tu.top is not None
             else lay_path(g2, pw.wound.skin, tp, width, bead, feet=feet, prof=prof(tp, feet), **kw).top)
    open_loop = lay_path(g2, pw.wound.skin, rest, width, rest.bead_height, feet=rest_feet,
                         prof=prof(rest, rest_feet), **kw).top
    m.update(remaining_layers=sorted(int(k) for k in np.unique(tp.layer)), n_waypoints=len(tp),
             n_strokes=tp.n_strokes, touch_ups=tu.as_dict(), deposited_volume_mm3=tp.bead_volume_mm3(width),
             planned_volume_mm3=rest.bead_volume_mm3(width),
             predicted_final_deviation_mm=dict(replanned=repair_figures(pw, final),
                                               as_planned=repair_figures(pw, open_loop)),
             time_s=time.perf_counter() - t0)
    return WoundReplan(pw.index, tp.transformed(Tinv), meas, pred, final, m)


_BLAS = []


def _one_blas_thread():
    """A context limiting BLAS to one thread (threadpoolctl; the library scan done once per process)."""
    from threadpoolctl import ThreadpoolController

    if not _BLAS:
        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1, user_api="blas")


def replan(scan: PointCloud, plan, after_layer: int, wound: int | None = None, preop=None) -> ReplanResult:
    """Re-plan the layers after ``after_layer`` from ``scan`` (module doc). ``plan``: a :class:`Plan`, or the
    folder ``jaxplan fill`` wrote (read with :func:`load_plan`; pass a :class:`Plan` to re-plan again fast).
    ``wound``: only that wound. Returns a :class:`ReplanResult` whose tool paths are in the scan's frame."""
    from .compare import motion, register

    t0 = time.perf_counter()
    if not isinstance(plan, Plan):
        plan = load_plan(plan, preop)
    if not isinstance(scan, PointCloud):
        raise JaxplanError("replan needs the scan as a PointCloud")
    sel = plan.wounds
    if wound is not None:
        if int(wound) not in plan.wounds:
            raise JaxplanError(f"--wound {wound}: the plan has no planned wound {wound} "
                               f"(planned: {', '.join(map(str, sorted(plan.wounds)))})")
        sel = {int(wound): plan.wounds[int(wound)]}
    top = max(pw.n_layers for pw in sel.values())
    K = int(after_layer)
    if not 1 <= K < top:
        raise JaxplanError(f"--after-layer {after_layer} is outside the plan's layers: after layer 1 to "
                           f"{top - 1} a layer is left to re-plan (" + ", ".join(
                               f"wound {k}: {pw.n_layers}" for k, pw in sorted(sel.items())) + " layers)")
    # small arrays throughout: OpenBLAS's thread pool only contends (a loaded 2-core machine), one thread
    with _one_blas_thread():
        reg = register(scan, plan.cloud, plan.healthy, min_fitness=0.5, cache=plan.reg_cache)
        S = scan.points @ reg.T[:3, :3].T + reg.T[:3, 3]  # the scan in the plan's frame
        Tinv = np.linalg.inv(reg.T)  # plan -> scan
        trans, ang = motion(Tinv)
        registration = dict(matrix=Tinv.tolist(), rmse_mm=reg.rmse, fitness=reg.fitness, translation_mm=trans,
                            rotation_deg=ang, stages=reg.stages)
        wounds = [_replan_wound(plan, pw, S, K, Tinv) for _, pw in sorted(sel.items())]
    R, t = Tinv[:3, :3], Tinv[:3, 3]
    sk = plan.skin
    skin = PointCloud(sk.points @ R.T + t, normals=None if sk.normals is None else sk.normals @ R.T,
                      fields=dict(sk.fields))
    return ReplanResult(Tinv, registration, wounds, skin, time.perf_counter() - t0)
