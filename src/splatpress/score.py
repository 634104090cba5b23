"""The modified render pass: every splat's contribution and the exact change in squared error if it were removed.

For one camera and its reference image, a single pass yields per splat j (thesis chapters 5.3 and 6.2):

- the contribution I_j(s) = Σ_x T_j·α_j (Eq. 5.2, here in pixel units: divide by W·H for the image fraction);
- ΔSE_j = Σ_x Σ_channels (c̃_j(x) − c_gt(x))² − (c(x) − c_gt(x))² (Eq. 6.2–6.3), the change in squared error
  of the rendered image (clamped to [0, 1], as it is displayed and scored) when splat j is removed.

The colour after removing j comes from the partial colours (Eq. 6.4–6.5), accumulated in float64 because a
removal divides their differences by (1 − α_j), up to 100×; transmittances stay float32, so every skip and stop
decision is the renderer's. With E_m the colour of the first m
composited splats of a pixel and T_m the transmittance after them, the pixel keeps its first j splats, and every
later splat's weight grows by 1/(1 − α_j):

    c̃_j = E_j + (E_K' − E_{j+1}) / (1 − α_j) + T_K'·c_bg / (1 − α_j).

The thesis takes K' = K, the pixel's stop index before the removal (6.2.2). That is exact only while the stop
does not move, and on opaque surfaces it does: dividing the later transmittances by (1 − α_j) can lift them back
above the 1e-4 stop and reveal splats behind it. The exact treatment (the default) keeps compositing past the stop
until T < 1e-6 (a removal raises T by at most 1/(1 − 0.99) = 100×) and takes K' as the first k ≥ K with
T_{k+1} < 1e-4·(1 − α_j). It also scores the splat the stop came before: it is never composited, yet removing
it lets the pixel go on compositing the splats behind it, from (E_K, T_K) until their own stop.
``exact=False`` gives the thesis's formula.

Each (tile, splat) intersection is written by one tile only, and the per-splat reduction runs in a fixed order in
float64, so the result is identical for every thread count.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numba
import numpy as np
from numba import prange
from tqdm import tqdm

from splatpress.cameras import Camera
from splatpress.render.binning import bin_tiles
from splatpress.render.composite import (
    _ALPHA_MAX,
    _ALPHA_MIN,
    _ONE,
    _T_STOP,
    _ZERO,
    P_B,
    P_CA,
    P_CB,
    P_CC,
    P_G,
    P_GATE,
    P_MX,
    P_MY,
    P_OP,
    P_R,
    balanced_tile_order,
    gaussian_power,
    pack_splats,
    row_masks,
)
from splatpress.render.project import TILE, project
from splatpress.render.schedule import claim
from splatpress.render.simd import exp32_call
from splatpress.scene import GaussianScene

F32 = np.float32
_T_TAIL = F32(1e-6)  # compositing continues past the stop down to this transmittance
TILE_PIXELS = TILE * TILE


@numba.njit(cache=True)
def _clip01(v: float) -> float:
    return min(1.0, max(0.0, v))


@numba.njit(cache=True)
def score_tile(tile, offsets, ranks, pack, width, height, tiles_x, gt, background, exact, contrib, dse, hits) -> float:
    """Score one tile: fills ``contrib``, ``dse`` and ``hits`` (the pixels a splat is composited in) at this tile's
    intersections (list positions); returns the
    tile's squared error of the rendered (clamped) image against ``gt``."""
    x0 = (tile % tiles_x) * TILE
    y0 = (tile // tiles_x) * TILE
    tw = min(TILE, width - x0)
    th = min(TILE, height - y0)
    start = offsets[tile]
    end = offsets[tile + 1]
    rows = np.zeros(TILE, np.uint32)
    row_mask = np.uint32((1 << tw) - 1)  # the pixels inside the image

    # pass 1: composite (and, for the exact treatment, go on past the stop recording the tail)
    trans = np.ones(TILE_PIXELS, np.float32)
    col = np.zeros((TILE_PIXELS, 3), np.float64)  # partial colours in float64: removals divide their differences
    state = np.full(TILE_PIXELS, 2, np.uint8)  # 0 compositing, 1 in the tail past the stop, 2 done
    stop_pos = np.full(TILE_PIXELS, end, np.int64)  # list position of the splat the stop came before
    final_col = np.zeros((TILE_PIXELS, 3), np.float64)
    final_t = np.ones(TILE_PIXELS, np.float32)
    for ly in range(th):
        for lx in range(tw):
            state[ly * TILE + lx] = 0
    # the stop splat's own removal: compositing resumes after it from (E_K, T_K) until its own stop ("shadow")
    shadow = np.zeros(TILE_PIXELS, np.uint8)  # 0 not started, 1 running, 2 finished
    shadow_t = np.ones(TILE_PIXELS, np.float32)
    shadow_col = np.zeros((TILE_PIXELS, 3), np.float64)
    n_live = tw * th
    cap = 4 * TILE_PIXELS
    tail_pix = np.empty(cap, np.int32)
    tail_val = np.empty((cap, 4), np.float64)  # T after the splat, then E after it
    n_tail = 0
    for j in range(start, end):
        if n_live == 0:
            break
        k = ranks[j]
        mx, my = pack[k, P_MX], pack[k, P_MY]
        ca, cb, cc = pack[k, P_CA], pack[k, P_CB], pack[k, P_CC]
        op, gate = pack[k, P_OP], pack[k, P_GATE]
        if row_masks(mx, my, ca, cb, cc, gate, x0, y0, rows) == 0:
            continue
        cr, cg, cbl = pack[k, P_R], pack[k, P_G], pack[k, P_B]
        for ly in range(th):
            m = rows[ly] & row_mask
            if m == 0:
                continue
            py = F32(y0 + ly)
            for lx in range(tw):
                if not (m >> np.uint32(lx)) & np.uint32(1):
                    continue
                p = ly * TILE + lx
                if state[p] == 2 and shadow[p] != 1:
                    continue
                pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                if pw > _ZERO or pw < gate:
                    continue
                alpha = min(_ALPHA_MAX, op * exp32_call(pw))
                if alpha < _ALPHA_MIN:
                    continue
                if shadow[p] == 1:
                    st = shadow_t[p]
                    st_next = st * (_ONE - alpha)
                    if st_next < _T_STOP:
                        shadow[p] = 2
                        if state[p] == 2:
                            n_live -= 1
                    else:
                        sw = float(alpha * st)
                        shadow_col[p, 0] += float(cr) * sw
                        shadow_col[p, 1] += float(cg) * sw
                        shadow_col[p, 2] += float(cbl) * sw
                        shadow_t[p] = st_next
                if state[p] == 2:
                    continue
                t = trans[p]
                test_t = t * (_ONE - alpha)
                if state[p] == 0:
                    if test_t >= _T_STOP:
                        w = float(alpha * t)
                        col[p, 0] += float(cr) * w
                        col[p, 1] += float(cg) * w
                        col[p, 2] += float(cbl) * w
                        trans[p] = test_t
                        continue
                    stop_pos[p] = j
                    final_col[p, 0] = col[p, 0]
                    final_col[p, 1] = col[p, 1]
                    final_col[p, 2] = col[p, 2]
                    final_t[p] = t
                    if not exact:
                        state[p] = 2
                        n_live -= 1
                        continue
                    state[p] = 1
                    shadow[p] = 1
                    shadow_t[p] = t
                    shadow_col[p, 0] = col[p, 0]
                    shadow_col[p, 1] = col[p, 1]
                    shadow_col[p, 2] = col[p, 2]
                w = float(alpha * t)
                col[p, 0] += float(cr) * w
                col[p, 1] += float(cg) * w
                col[p, 2] += float(cbl) * w
                trans[p] = test_t
                if n_tail == cap:
                    cap *= 2
                    grown_pix = np.empty(cap, np.int32)
                    grown_val = np.empty((cap, 4), np.float64)
                    grown_pix[:n_tail] = tail_pix[:n_tail]
                    grown_val[:n_tail] = tail_val[:n_tail]
                    tail_pix, tail_val = grown_pix, grown_val
                tail_pix[n_tail] = p
                tail_val[n_tail, 0] = test_t
                tail_val[n_tail, 1] = col[p, 0]
                tail_val[n_tail, 2] = col[p, 1]
                tail_val[n_tail, 3] = col[p, 2]
                n_tail += 1
                if test_t < _T_TAIL:
                    state[p] = 2
                    if shadow[p] != 1:
                        n_live -= 1
    for p in range(TILE_PIXELS):
        if stop_pos[p] == end:  # never stopped: the final colour is what was composited
            final_col[p, 0] = col[p, 0]
            final_col[p, 1] = col[p, 1]
            final_col[p, 2] = col[p, 2]
            final_t[p] = trans[p]
    # each pixel's tail entries, contiguous and in compositing order (a stable counting sort by pixel)
    tail_start = np.zeros(TILE_PIXELS + 1, np.int64)
    for e in range(n_tail):
        tail_start[tail_pix[e] + 1] += 1
    for p in range(TILE_PIXELS):
        tail_start[p + 1] += tail_start[p]
    fill = tail_start[:TILE_PIXELS].copy()
    tails = np.empty((max(n_tail, 1), 4), np.float64)
    for e in range(n_tail):
        p = tail_pix[e]
        tails[fill[p]] = tail_val[e]
        fill[p] += 1

    # per pixel: the rendered (clamped) colour and its squared error
    shown = np.zeros((TILE_PIXELS, 3), np.float64)
    tile_se = 0.0
    for ly in range(th):
        for lx in range(tw):
            p = ly * TILE + lx
            for ch in range(3):
                shown[p, ch] = _clip01(float(final_col[p, ch]) + float(final_t[p]) * background[ch])
                e = shown[p, ch] - float(gt[y0 + ly, x0 + lx, ch])
                tile_se += e * e

    # the stop splat: it is not composited, but removing it lets the pixel go on (the shadow colour)
    if exact:
        for ly in range(th):
            for lx in range(tw):
                p = ly * TILE + lx
                if stop_pos[p] == end:
                    continue
                d = 0.0
                for ch in range(3):
                    g = float(gt[y0 + ly, x0 + lx, ch])
                    r = _clip01(shadow_col[p, ch] + float(shadow_t[p]) * background[ch]) - g
                    q = shown[p, ch] - g
                    d += r * r - q * q
                dse[stop_pos[p]] += d

    # pass 2: composite again; for every composited splat, its contribution and the removal's ΔSE
    trans2 = np.ones(TILE_PIXELS, np.float32)
    col2 = np.zeros((TILE_PIXELS, 3), np.float64)
    last = start
    for ly in range(th):
        for lx in range(tw):
            last = max(last, stop_pos[ly * TILE + lx])
    for j in range(start, last):
        k = ranks[j]
        mx, my = pack[k, P_MX], pack[k, P_MY]
        ca, cb, cc = pack[k, P_CA], pack[k, P_CB], pack[k, P_CC]
        op, gate = pack[k, P_OP], pack[k, P_GATE]
        if row_masks(mx, my, ca, cb, cc, gate, x0, y0, rows) == 0:
            continue
        cr, cg, cbl = pack[k, P_R], pack[k, P_G], pack[k, P_B]
        c_splat = (cr, cg, cbl)
        acc_i = 0.0
        acc_d = 0.0
        acc_n = 0
        for ly in range(th):
            m = rows[ly] & row_mask
            if m == 0:
                continue
            py = F32(y0 + ly)
            for lx in range(tw):
                if not (m >> np.uint32(lx)) & np.uint32(1):
                    continue
                p = ly * TILE + lx
                if j >= stop_pos[p]:
                    continue
                pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                if pw > _ZERO or pw < gate:
                    continue
                alpha = min(_ALPHA_MAX, op * exp32_call(pw))
                if alpha < _ALPHA_MIN:
                    continue
                t = trans2[p]
                w = float(alpha * t)
                acc_i += w
                acc_n += 1
                # E_{K'} and T_{K'} after the removal
                keep = 1.0 / (1.0 - float(alpha))
                e_r = float(final_col[p, 0])
                e_g = float(final_col[p, 1])
                e_b = float(final_col[p, 2])
                t_end = float(final_t[p])
                if exact:
                    # the tail's T decreases: binary-search the first entry below the moved stop; the entries
                    # before it are composited once splat j is gone
                    threshold = float(_T_STOP * (_ONE - alpha))
                    lo = tail_start[p]
                    hi = tail_start[p + 1]
                    while lo < hi:
                        mid = (lo + hi) // 2
                        if tails[mid, 0] < threshold:
                            hi = mid
                        else:
                            lo = mid + 1
                    if lo > tail_start[p]:
                        t_end = tails[lo - 1, 0]
                        e_r = tails[lo - 1, 1]
                        e_g = tails[lo - 1, 2]
                        e_b = tails[lo - 1, 3]
                d = 0.0
                gy = y0 + ly
                gx = x0 + lx
                e_end = (e_r, e_g, e_b)
                for ch in range(3):
                    before = float(col2[p, ch])
                    after = before + float(c_splat[ch]) * w
                    removed = before + (e_end[ch] - after) * keep + t_end * keep * background[ch]
                    g = float(gt[gy, gx, ch])
                    r = _clip01(removed) - g
                    s = shown[p, ch] - g
                    d += r * r - s * s
                acc_d += d
                col2[p, 0] += float(cr) * w
                col2[p, 1] += float(cg) * w
                col2[p, 2] += float(cbl) * w
                trans2[p] = t * (_ONE - alpha)
        contrib[j] += acc_i
        dse[j] += acc_d
        hits[j] += acc_n
    return tile_se


@numba.njit(parallel=True, cache=True)
def _score_kernel(tile_order, offsets, ranks, pack, width, height, tiles_x, gt, background, exact, contrib, dse,
                  hits, tile_se, lanes):
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        while True:
            k = claim(next_item)
            if k >= tile_order.shape[0]:
                break
            tile = tile_order[k]
            tile_se[tile] = score_tile(tile, offsets, ranks, pack, width, height, tiles_x, gt, background, exact,
                                       contrib, dse, hits)


@numba.njit(cache=True)
def _reduce_by_splat(ids, per_intersection, out):
    """out[ids[j]] += per_intersection[j] in intersection order: a fixed order, so a fixed float64 result."""
    for j in range(ids.shape[0]):
        out[ids[j]] += per_intersection[j]


@dataclass
class CameraScore:
    """One camera's scores, per splat (float64): contribution Σ_x T·α in pixels (Eq. 5.2 × W·H) and ΔSE (Eq. 6.3)."""

    contribution: np.ndarray
    delta_se: np.ndarray
    pixels: int
    squared_error: float  # of the rendered, clamped image against the reference
    hits: np.ndarray  # int64: the pixels each splat is composited in (the hit count of LightGaussian's score)


def score_camera(scene: GaussianScene, camera: Camera, image: np.ndarray, exact: bool = True,
                 background: np.ndarray | None = None) -> CameraScore:
    """The modified render pass for one camera against its reference ``image`` (H, W, 3) in [0, 1]."""
    gt = np.ascontiguousarray(image, dtype=np.float32)
    if gt.shape != (camera.height, camera.width, 3):
        raise ValueError(f"reference image has shape {gt.shape}, camera {camera.name} is "
                         f"{camera.width}x{camera.height}")
    bg = np.zeros(3) if background is None else np.asarray(background, np.float64).reshape(3)
    proj = project(scene, camera)
    bins = bin_tiles(proj)
    pack = pack_splats(bins.order, proj.means2d, proj.conics, proj.opacities, bins.gates, proj.colors, proj.depths)
    n_int = bins.num_intersections
    contrib_int = np.zeros(n_int, np.float64)
    dse_int = np.zeros(n_int, np.float64)
    hits_int = np.zeros(n_int, np.int64)
    tile_se = np.zeros(bins.tiles_x * bins.tiles_y, np.float64)
    _score_kernel(balanced_tile_order(bins), bins.offsets, bins.ranks, pack, camera.width, camera.height,
                  bins.tiles_x, gt, bg, exact, contrib_int, dse_int, hits_int, tile_se, numba.get_num_threads())
    contribution = np.zeros(scene.num_splats, np.float64)
    delta_se = np.zeros(scene.num_splats, np.float64)
    _reduce_by_splat(bins.ids, contrib_int, contribution)
    _reduce_by_splat(bins.ids, dse_int, delta_se)
    hits = np.bincount(bins.ids, weights=hits_int, minlength=scene.num_splats).astype(np.int64)  # exact below 2^53
    return CameraScore(contribution, delta_se, camera.width * camera.height, float(tile_se.sum()), hits)


#: Per-view MSE floor of the view-weighted objective (50 dB): views matched better than this (a self-referenced
#: start) weigh the same, instead of dividing by an MSE of float rounding.
VIEW_MSE_FLOOR = 1e-5

OBJECTIVES = ("views", "pooled")


@dataclass
class SceneScore:
    """Scores summed over cameras.

    ``contribution`` is I_k of Eq. 5.3 (the mean over cameras of the fraction of each image the splat draws);
    ``delta_se`` is ΔSE_k of Eq. 6.3 summed over every pixel and channel of every image, and ``delta_mse`` the
    same averaged (ΔMSE_k, 6.3).

    The pooled ΔMSE weighs every pixel alike, so views that are matched worst (the largest squared error) dominate
    it, while the quality people report is the mean over views of each view's PSNR. ``delta_rel`` is
    Σ_v ΔSE_k(v) / SE(v) (per-view MSE floored at ``VIEW_MSE_FLOOR``): to first order, the change in
    Σ_v ln MSE(v), i.e. in the mean per-view PSNR, that removing splat k causes. ``objective_dmse("views")``
    expresses it in MSE units at the views' geometric-mean MSE M — the pooled ΔMSE when all views are matched
    equally well — so that ΔMSE_MAX means the same for both objectives.
    """

    contribution: np.ndarray
    delta_se: np.ndarray
    values: int  # pixels × channels summed over the cameras
    squared_error: float  # of the current renders against the references, summed
    hits: np.ndarray  # int64: composited pixels summed over the cameras
    delta_rel: np.ndarray  # Σ_v ΔSE_k(v) / SE(v), the per-view squared errors floored
    view_mse: np.ndarray  # each view's MSE against its reference (not floored)

    @property
    def delta_mse(self) -> np.ndarray:
        return self.delta_se / max(self.values, 1)

    @property
    def mse(self) -> float:
        return self.squared_error / max(self.values, 1)

    @property
    def geo_mse(self) -> float:
        """Geometric mean of the floored per-view MSEs: −10·log10 of it is the mean per-view PSNR."""
        if self.view_mse.size == 0:
            return 0.0
        return float(np.exp(np.mean(np.log(np.maximum(self.view_mse, VIEW_MSE_FLOOR)))))

    def objective_mse(self, objective: str = "views") -> float:
        """The scene's error under ``objective``: the pooled MSE, or the views' geometric-mean MSE."""
        return self.mse if objective == "pooled" else self.geo_mse

    def psnr(self, objective: str = "views") -> float:
        """The pooled PSNR, or the mean of the per-view PSNRs (not floored; inf where a view matches exactly)."""
        if objective == "pooled":
            return 10.0 * math.log10(1.0 / self.mse) if self.mse > 0 else math.inf
        if self.view_mse.size == 0 or (self.view_mse <= 0).any():
            return math.inf
        return float(np.mean(-10.0 * np.log10(self.view_mse)))

    def objective_dmse(self, objective: str = "views") -> np.ndarray:
        """Each splat's removal cost under ``objective`` in MSE units: ΔMSE_k (pooled) or M·delta_rel_k / V."""
        if objective == "pooled":
            return self.delta_mse
        return self.geo_mse * self.delta_rel / max(self.view_mse.size, 1)

    def subset(self, keep: np.ndarray) -> SceneScore:
        """The per-splat arrays restricted to ``keep`` (the per-view totals unchanged)."""
        return replace(self, contribution=self.contribution[keep], delta_se=self.delta_se[keep],
                       hits=self.hits[keep], delta_rel=self.delta_rel[keep])


def score_views(scene: GaussianScene, views: Sequence[tuple[Camera, np.ndarray]], exact: bool = True,
                background: np.ndarray | None = None, progress: bool = True, desc: str = "score",
                on_camera: Callable[[int, CameraScore], None] | None = None) -> SceneScore:
    """Score ``scene`` against every (camera, reference image) pair; cameras are summed in their given order."""
    contribution = np.zeros(scene.num_splats, np.float64)
    delta_se = np.zeros(scene.num_splats, np.float64)
    delta_rel = np.zeros(scene.num_splats, np.float64)
    hits = np.zeros(scene.num_splats, np.int64)
    view_mse = np.zeros(len(views), np.float64)
    values = 0
    squared_error = 0.0
    for index, (camera, image) in enumerate(tqdm(views, desc=desc, unit="view", disable=not progress, leave=False)):
        cs = score_camera(scene, camera, image, exact, background)
        contribution += cs.contribution / cs.pixels
        delta_se += cs.delta_se
        view_mse[index] = cs.squared_error / (3 * cs.pixels)
        delta_rel += cs.delta_se / (3 * cs.pixels * max(view_mse[index], VIEW_MSE_FLOOR))
        hits += cs.hits
        values += 3 * cs.pixels
        squared_error += cs.squared_error
        if on_camera is not None:
            on_camera(index, cs)
    return SceneScore(contribution / max(len(views), 1), delta_se, values, squared_error, hits, delta_rel, view_mse)
