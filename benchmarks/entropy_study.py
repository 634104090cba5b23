"""How many bits per splat better entropy modelling would save over today's zstd-22 frames: a measurement, no format
change.

For each scene (a ``.ply`` model encoded at the default :class:`CodecParams`, or a ``.splatpress`` file as written),
the quantized integer streams are read back from the container exactly as the decoder sees them, and per attribute
class (position = octree + splats per leaf, scale, opacity, rotation, DC, AC) this prints, in bits per splat:

1. ``zstd``: the stream's zstd frame as the container stores it (bytes × 8 / N; the header is not counted);
2. ``order-0``: the empirical order-0 entropy of the stream's symbols, per component (a static code's lower bound,
   its table not counted; DC as stored, i.e. differences along the octree order);
3. ``model``: the ideal code length Σ −log2 p of the best causal adaptive context model tried, every probability
   rebuilt from what a decoder has already decoded: Krichevsky–Trofimov counts per context (p = (n_s + α)/(n + Kα),
   α ½ or 1/16, optionally halving a context's counts past 1,024), a value coded either directly (alphabet the
   stream's range, 32 side bits) or as a JPEG XL hybrid-uint token (zigzag value: 0–15 as is, above as exponent and
   one mantissa bit) with the remaining mantissa bits stored raw. Side information (quantile bucket edges, 16 bits
   each; value ranges) is counted. Models tried:

   - octree: the occupancy coded bit by bit in level order (a split flag per node, then 8 child bits, the 8th free
     when the first 7 are 0), with contexts from the bit index, the node's bits already coded, the depth, the 6
     face neighbours of the node on its own level (all known once the level above is decoded: G-PCC's parent-level
     neighbourhood) and the 6 face neighbours of the child cell on the child level whose bits are already known
     (earlier nodes of the level, earlier bits of this node); and the bytes depth first or level by level as
     256-symbol tables, alone or conditioned on the parent's mask or its popcount and the depth;
   - splats per leaf: order 0;
   - scale, opacity, rotation, DC, AC, per component: conditioned on (a) the previous splat in the (depth-first)
     splat order, (b) the nearest earlier splat in space (positions are decoded before every attribute; nearest of
     the 16 nearest with a smaller index, else the previous splat) or the mean of up to 4 such, (c) the splat's own
     earlier components (AC: the same channel's previous coefficient and the previous channel), as contexts
     (values bucketed by per-component quantiles, AC by signed magnitude class) or as predictors (the residual
     coded); a match flag (the splat's whole vector equals the previous splat's or one of the 4 nearest earlier
     ones', as cloned splats keep their parent's values) before the best three of those. For AC also: the
     fraction of all-zero AC vectors, the zero/non-zero pattern's entropy apart from the non-zero values', an
     all-zero flag, tables shared per SH band and channel, and significance bits (given the nearest's and the
     splat's earlier significance) followed by the non-zero values;
4. the best of 2 and 3 per class, and the totals.

Run: ``python -m benchmarks.entropy_study [--files A.ply B.splatpress ...]`` (default: the trained scene
``../shared/data/trained_ply_unpaired/point_cloud.ply``). Writes ``benchmarks/results/entropy_study.json`` and
``.md``. The committed results are of the trained scene and of the README example compressed the quick way
(``splatpress example DIR``, then ``splatpress compress -m DIR/model -s DIR/data -o ex.splatpress --iterations 8
--final-iterations 2``: culled and compacted). ``--smoke``: the code-length arithmetic checked against closed
forms on hand-made sequences, then a generated 1,500-splat scene; results into the smoke folder.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from benchmarks.results_io import relative, write_results
from splatpress import codec
from splatpress.codec import container, entropy, octree, streams
from splatpress.codec.params import CodecParams

ROOT = Path(__file__).resolve().parents[1]
TRAINED = ROOT.parent / "shared" / "data" / "trained_ply_unpaired" / "point_cloud.ply"
CLASSES = container.CLASSES
ATTRIBUTES = ("scale", "opacity", "rotation", "dc", "ac")
#: Stream indices of each class in :data:`container.STREAMS`.
STREAM_OF_CLASS = {"position": [0, 1], "scale": [2], "opacity": [3], "rotation": [4], "dc": [5], "ac": [6]}
ALPHAS = (0.5, 1.0 / 16.0)
HALVE_LIMITS = (0, 1024)  # 0: never halve
TOKEN_ALPHABET = 74  # hybrid-uint tokens of values below 2^33
RANGE_SIDE_BITS = 32.0
EDGE_SIDE_BITS = 16.0
BUCKETS = 8
NEIGHBOURS = 16
_STACK = octree.MAX_DEPTH + 2


# --- code lengths --------------------------------------------------------------------------------------------------


def order0_bits(symbols: np.ndarray) -> float:
    """Total empirical order-0 entropy of a 1-D symbol array, n·H in bits."""
    if symbols.size == 0:
        return 0.0
    _, counts = np.unique(symbols, return_counts=True)
    c = counts.astype(np.float64)
    return float(-(c * np.log2(c / c.sum())).sum())


def order0_bits_per_component(values: np.ndarray) -> float:
    """Σ over the columns of an (n, C) array of each column's order-0 total (bits)."""
    v = values.reshape(values.shape[0], -1)
    return sum(order0_bits(v[:, c]) for c in range(v.shape[1]))


@numba.njit(cache=True, nogil=True)
def _kt_bits(symbols: np.ndarray, contexts: np.ndarray, num_contexts: int, k: int, alpha: float,
             limit: int) -> float:
    """Σ −log2 p of adaptive KT counts per context: p(s) = (n_s + α)/(n + Kα); counts halved (rounded up) when a
    context's total passes ``limit`` (0: never)."""
    counts = np.zeros((num_contexts, k))
    totals = np.zeros(num_contexts)
    bits = 0.0
    ka = k * alpha
    for i in range(symbols.shape[0]):
        c = contexts[i]
        s = symbols[i]
        bits -= math.log2((counts[c, s] + alpha) / (totals[c] + ka))
        counts[c, s] += 1.0
        totals[c] += 1.0
        if limit > 0 and totals[c] > limit:
            t = 0.0
            for j in range(k):
                counts[c, j] = math.floor((counts[c, j] + 1.0) / 2.0)
                t += counts[c, j]
            totals[c] = t
    return bits


def kt_bits(symbols: np.ndarray, contexts: np.ndarray | None = None, k: int | None = None, alpha: float = 0.5,
            limit: int = 0) -> float:
    """Ideal adaptive code length (bits) of ``symbols`` (0 ≤ s < k) with one KT table per distinct context."""
    sym = np.ascontiguousarray(symbols, dtype=np.int64).reshape(-1)
    if sym.size == 0:
        return 0.0
    k = int(sym.max()) + 1 if k is None else k
    if contexts is None:
        ctx, nctx = np.zeros(sym.size, np.int64), 1
    else:
        uniq, inv = np.unique(np.asarray(contexts).reshape(-1), return_inverse=True)
        ctx, nctx = inv.astype(np.int64).reshape(-1), uniq.size
    return float(_kt_bits(sym, ctx, nctx, k, alpha, limit))


def kt_closed_form(symbols: np.ndarray, contexts: np.ndarray, k: int, alpha: float) -> float:
    """The same code length without halving, order-free: −log2 Π_c Γ(Kα)/Γ(n_c + Kα) · Π_s Γ(n_cs + α)/Γ(α)."""
    nats = 0.0
    for c in np.unique(contexts):
        counts = np.bincount(symbols[contexts == c], minlength=k)
        nats += math.lgamma(k * alpha) - math.lgamma(counts.sum() + k * alpha)
        nats += sum(math.lgamma(n + alpha) - math.lgamma(alpha) for n in counts)
    return -nats / math.log(2.0)


def tokens(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hybrid-uint split of signed values (JPEG XL, split exponent 4, one mantissa bit in the token): zigzag u;
    u < 16 is its own token, else token 16 + 2(e − 4) + (next bit below the leading one), e = ⌊log2 u⌋, with e − 1
    raw bits. Returns (tokens, raw bit counts)."""
    u = streams.zigzag(np.asarray(values).reshape(-1)).astype(np.int64)
    e = np.zeros_like(u)
    big = u >= 16
    e[big] = np.floor(np.log2(u[big].astype(np.float64))).astype(np.int64)
    e[big] += (u[big] >> e[big]) >= 2  # float log2 may round up or down near powers of two
    e[big] -= (u[big] >> e[big]) == 0
    tok = np.where(big, 16 + 2 * (e - 4) + ((u >> np.maximum(e - 1, 0)) & 1), u)
    return tok, np.where(big, e - 1, 0)


def untokens(tok: np.ndarray, raw: np.ndarray) -> np.ndarray:
    """Inverse of :func:`tokens` given the raw bits' values (``raw``: u's low e − 1 bits); zigzag u."""
    e = (tok - 16) // 2 + 4
    top = (2 + ((tok - 16) & 1)) << np.maximum(e - 1, 0)
    return np.where(tok < 16, tok, top + raw)


def value_bits(values: np.ndarray, contexts: np.ndarray | None) -> tuple[float, str]:
    """The least ideal code length (bits) of signed ``values`` under ``contexts``, over the coders: direct (range
    as side bits) or hybrid-uint tokens + raw bits, each with α of :data:`ALPHAS` and the halving limits."""
    v = np.asarray(values, dtype=np.int64).reshape(-1)
    if v.size == 0:
        return 0.0, "empty"
    best = (math.inf, "")
    lo, k = int(v.min()), int(v.max() - v.min()) + 1
    tok, raw = tokens(v)
    extra = float(raw.sum())
    for alpha in ALPHAS:
        for limit in HALVE_LIMITS:
            tag = f"α={alpha:g}" + (f", halve@{limit}" if limit else "")
            if k <= 4096:
                b = kt_bits(v - lo, contexts, k, alpha, limit) + RANGE_SIDE_BITS
                best = min(best, (b, f"direct {tag}"))
            b = kt_bits(tok, contexts, TOKEN_ALPHABET, alpha, limit) + extra
            best = min(best, (b, f"token {tag}"))
    return best


def self_check() -> None:
    """The arithmetic against hand computation and closed forms (raises AssertionError)."""
    # KT, α = ½, on 0 0 1: ½ · ¾ · (½/3) = 1/16, 4 bits
    assert abs(kt_bits(np.array([0, 0, 1]), None, 2) - 4.0) < 1e-12
    # KT on a ternary sequence with two contexts, against the Γ-function form (order-free)
    rng = np.random.default_rng(5)
    sym, ctx = rng.integers(0, 3, 200), rng.integers(0, 2, 200)
    for alpha in ALPHAS:
        assert abs(kt_bits(sym, ctx, 3, alpha) - kt_closed_form(sym, ctx, 3, alpha)) < 1e-9
    # halving past 2 on 0 0 0 1: ½ · ¾ · ⅚, counts (3, 0) → (2, 0), then p(1) = ½/3: −log2(15/288)
    assert abs(kt_bits(np.array([0, 0, 0, 1]), None, 2, 0.5, 2) - math.log2(288 / 15)) < 1e-12
    # order 0: 4 symbols, each 8 times: 2 bits each; one symbol repeated: 0 bits
    assert abs(order0_bits(np.repeat(np.arange(4), 8)) - 64.0) < 1e-12
    assert order0_bits(np.zeros(10, np.int64)) == 0.0
    # i.i.d. uniform over 16 symbols: the order-0 estimate and the adaptive cost both near 4 bits/symbol
    u = rng.integers(0, 16, 20000)
    assert 3.99 < order0_bits(u) / u.size <= 4.0 and 4.0 < kt_bits(u, None, 16) / u.size < 4.01
    # tokens: exact round trip, and the value range they claim
    v = np.concatenate([np.arange(-70000, 70000, 7), [2**31 - 1, -(2**31)]])
    tok, nraw = tokens(v)
    u = streams.zigzag(v).astype(np.int64)
    low = u & ((np.int64(1) << nraw) - 1)
    assert np.array_equal(untokens(tok, low), u) and tok.max() < TOKEN_ALPHABET
    assert np.array_equal(tok[:3], tokens(np.array([-70000, -69993, -69986]))[0])


# --- the streams of a file -----------------------------------------------------------------------------------------


@dataclass
class Scene:
    """A file's quantized streams as its decoder sees them, in the depth-first splat order."""

    name: str
    num_splats: int
    occupancy: np.ndarray  # depth-first occupancy bytes
    level_order: bool  # the file stores them level by level
    leaf_extra: np.ndarray  # splats per leaf − 1
    values: dict[str, np.ndarray]  # attribute → (N, C) int64; DC as absolute values
    stored: dict[str, np.ndarray]  # attribute → (N, C) int64 as stored (DC differences when the header says so)
    positions: np.ndarray  # decoded positions (N, 3)
    zstd_bytes: list[int]  # per stream, as the container holds them
    file_bytes: int
    header_bytes: int


def scene_of_bytes(data: bytes, name: str) -> Scene:
    header = container.read_header(data, name)
    vals = codec.stream_values(data, name)[:len(container.STREAMS)]  # the octree depth first
    occ = vals[0].reshape(-1).astype(np.uint8)
    level = bool(header.layouts[0] & streams.LEVEL_ORDER)
    extra = vals[1].reshape(-1).astype(np.int64)
    positions = octree.decode_positions(occ, extra + 1, np.array(header.origin), header.side)
    stored = dict(zip(ATTRIBUTES, (v.astype(np.int64) for v in vals[2:]), strict=True))
    values = dict(stored)
    if header.dc_differential:
        values["dc"] = np.cumsum(stored["dc"], axis=0)
    if header.frame_mode == container.PER_STREAM:
        sizes = list(header.frame_lengths[:len(container.STREAMS)])
    else:  # one frame for all: each stream's own frame stands in
        sizes = [len(entropy.compress(bytes(r))) for r in container.read_streams(data, header, name)]
    return Scene(name, header.num_splats, occ, level, extra, values, stored, positions, sizes, len(data),
                 header.header_size)


def load_scene(path: Path) -> Scene:
    if path.suffix == ".ply":
        from splatpress.io.ply import read_ply

        return scene_of_bytes(codec.encode_scene(read_ply(path), None, CodecParams()).data, path.name)
    return scene_of_bytes(path.read_bytes(), path.name)


# --- octree --------------------------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _dfs_nodes(occ: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth, cell (x, y, z at that depth) and parent of every node of a valid depth-first stream."""
    n = occ.shape[0]
    depth = np.zeros(n, np.int64)
    cell = np.zeros((n, 3), np.int64)
    parent = np.full(n, -1, np.int64)
    st_node = np.zeros(_STACK, np.int64)
    st_mask = np.zeros(_STACK, np.int64)
    d = 0
    x = y = z = 0
    par = -1
    for pos in range(n):
        depth[pos] = d
        cell[pos, 0] = x
        cell[pos, 1] = y
        cell[pos, 2] = z
        parent[pos] = par
        b = np.int64(occ[pos])
        if b == 0:
            while d > 0 and st_mask[d - 1] == 0:
                d -= 1
            if d == 0:
                break
            p = st_node[d - 1]
            m = st_mask[d - 1]
        else:
            st_node[d] = pos
            st_mask[d] = b
            p = pos
            m = b
            d += 1
        k = 0
        while not (m >> k) & 1:
            k += 1
        st_mask[d - 1] = m & (m - 1)
        par = p
        x = 2 * cell[p, 0] + (k & 1)
        y = 2 * cell[p, 1] + ((k >> 1) & 1)
        z = 2 * cell[p, 2] + ((k >> 2) & 1)
    return depth, cell, parent


@numba.njit(cache=True, nogil=True)
def _hash(d: int, x: int, y: int, z: int, mask: int) -> int:
    h = (x * 73856093) ^ (y * 19349663) ^ (z * 83492791) ^ (d * 2654435761)
    return h & mask


@numba.njit(cache=True, nogil=True)
def _level_events(depth: np.ndarray, cell: np.ndarray, occ: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The binary decisions of level-order bit coding and their features, nodes in level order.

    Returns (split, bits): ``split`` one row per node (symbol, depth, same-level neighbours existing, of those
    already coded the split ones); ``bits`` one row per coded child bit (symbol, bit index, bits of the node already
    coded, depth, near parent-level neighbours as 3 bits, far ones existing, known occupied child-level neighbours,
    unknown ones). A node's 8th bit is not coded when its first 7 are 0.
    """
    n = depth.shape[0]
    size = 1
    while size < 4 * n:
        size *= 2
    table = np.full(size, -1, np.int64)
    hmask = size - 1
    for i in range(n):
        h = _hash(depth[i], cell[i, 0], cell[i, 1], cell[i, 2], hmask)
        while table[h] >= 0:
            h = (h + 1) & hmask
        table[h] = i
    split = np.zeros((n, 4), np.int64)
    bits = np.zeros((8 * n, 8), np.int64)
    nb = 0
    nbr = np.zeros(3, np.int64)
    for i in range(n):
        d = depth[i]
        mask = np.int64(occ[i])
        exist = 0
        coded_split = 0
        near = np.zeros((3, 2), np.int64)  # [axis, side]: the neighbour at −1 / +1 exists
        for a in range(3):
            for side in range(2):
                for t in range(3):
                    nbr[t] = cell[i, t]
                nbr[a] += 2 * side - 1
                j = _find(table, hmask, depth, cell, d, nbr[0], nbr[1], nbr[2])
                if j >= 0:
                    exist += 1
                    near[a, side] = 1
                    if j < i and occ[j] != 0:
                        coded_split += 1
        split[i, 0] = 1 if mask != 0 else 0
        split[i, 1] = d
        split[i, 2] = exist
        split[i, 3] = coded_split
        if mask == 0:
            continue
        for o in range(8):
            prior = mask & ((1 << o) - 1)
            if o == 7 and prior == 0:
                break
            oc = np.array([o & 1, (o >> 1) & 1, (o >> 2) & 1])
            near3 = near[0, oc[0]] | (near[1, oc[1]] << 1) | (near[2, oc[2]] << 2)
            far = near[0, 1 - oc[0]] + near[1, 1 - oc[1]] + near[2, 1 - oc[2]]
            known_occ = 0
            unknown = 0
            for a in range(3):
                for side in range(2):
                    if side == oc[a]:  # the neighbour across the parent's face: another node's child
                        for t in range(3):
                            nbr[t] = cell[i, t]
                        nbr[a] += 2 * side - 1
                        j = _find(table, hmask, depth, cell, d, nbr[0], nbr[1], nbr[2])
                        if j < 0:
                            continue  # known empty
                        o2 = o ^ (1 << a)
                        if j < i:
                            known_occ += (np.int64(occ[j]) >> o2) & 1
                        else:
                            unknown += 1
                    else:  # a sibling inside this node
                        o2 = o ^ (1 << a)
                        if o2 < o:
                            known_occ += (mask >> o2) & 1
                        else:
                            unknown += 1
            bits[nb, 0] = (mask >> o) & 1
            bits[nb, 1] = o
            bits[nb, 2] = prior
            bits[nb, 3] = d
            bits[nb, 4] = near3
            bits[nb, 5] = far
            bits[nb, 6] = known_occ
            bits[nb, 7] = unknown
            nb += 1
    return split, bits[:nb]


@numba.njit(cache=True, nogil=True)
def _find(table: np.ndarray, hmask: int, depth: np.ndarray, cell: np.ndarray, d: int, x: int, y: int,
          z: int) -> int:
    if x < 0 or y < 0 or z < 0 or x >= (1 << d) or y >= (1 << d) or z >= (1 << d):
        return -1
    h = _hash(d, x, y, z, hmask)
    while table[h] >= 0:
        j = table[h]
        if depth[j] == d and cell[j, 0] == x and cell[j, 1] == y and cell[j, 2] == z:
            return j
        h = (h + 1) & hmask
    return -1


def _combine(*features: np.ndarray) -> np.ndarray:
    """One context id per row from small non-negative integer features (mixed radix)."""
    out = np.zeros(features[0].shape[0], np.int64)
    for f in features:
        f = np.asarray(f, np.int64)
        out = out * (int(f.max()) + 1 if f.size else 1) + f
    return out


def _popcount(b: np.ndarray) -> np.ndarray:
    return np.unpackbits(b.astype(np.uint8)[:, None], axis=1).sum(axis=1).astype(np.int64)


def octree_models(s: Scene) -> dict[str, float]:
    """Ideal code length (bits) of the occupancy under each model."""
    occ = s.occupancy
    depth, cell, parent = _dfs_nodes(occ)
    level = np.argsort(depth, kind="stable")
    split, bits = _level_events(depth[level], np.ascontiguousarray(cell[level]), occ[level])
    out: dict[str, float] = {}

    def binary(sym: np.ndarray, ctx: np.ndarray) -> float:
        return min(kt_bits(sym, ctx, 2, a, lim) for a in ALPHAS for lim in HALVE_LIMITS)

    sd, sx, sc = np.minimum(split[:, 1], 24), split[:, 2], split[:, 3]
    split_depth = binary(split[:, 0], sd)
    split_nbr = binary(split[:, 0], _combine(sd, sx, sc))
    o, prior, d, near3, far, kocc, unk = (bits[:, i] for i in range(1, 8))
    pc = np.minimum(_popcount(prior), 3)
    dd = np.minimum(d, 24)
    b = bits[:, 0]
    out["level bits: (bit, prior bits); split: depth"] = split_depth + binary(b, _combine(o, prior))
    out["level bits: (bit, prior bits, depth); split: depth"] = split_depth + binary(b, _combine(o, prior, dd))
    out["level bits: (bit, prior popcount, parent-level near 3 + far count); split: depth, neighbours"] = \
        split_nbr + binary(b, _combine(o, pc, near3, far))
    out["level bits: (bit, prior popcount, child-level known occupied, unknown); split: depth, neighbours"] = \
        split_nbr + binary(b, _combine(o, pc, kocc, unk))
    out["level bits: (bit, prior popcount, near 3, far, child known occ, unknown); split: depth, neighbours"] = \
        split_nbr + binary(b, _combine(o, pc, near3, far, kocc, unk))
    out["level bits: (bit, prior popcount, near 3, child known occ, unknown, depth); split: depth, neighbours"] = \
        split_nbr + binary(b, _combine(o, pc, near3, kocc, unk, dd))
    out["level bits: (bit, prior bits, near 3, child known occ); split: depth, neighbours"] = \
        split_nbr + binary(b, _combine(o, prior, near3, np.minimum(kocc, 3)))

    def bytes_model(sym: np.ndarray, ctx: np.ndarray | None) -> float:
        return min(kt_bits(sym, ctx, 256, a, lim) for a in ALPHAS for lim in HALVE_LIMITS)

    pmask = np.where(parent >= 0, occ[np.maximum(parent, 0)], 0).astype(np.int64)
    ppc = _popcount(pmask)
    dfd = np.minimum(depth, 24)
    out["depth-first bytes, adaptive order 0"] = bytes_model(occ, None)
    out["depth-first bytes given parent popcount"] = bytes_model(occ, ppc)
    out["depth-first bytes given parent popcount, depth"] = bytes_model(occ, _combine(ppc, dfd))
    out["depth-first bytes given parent mask"] = bytes_model(occ, pmask)
    out["depth-first bytes given previous byte"] = bytes_model(occ, np.concatenate([[256], occ[:-1]]).astype(np.int64))
    out["level-order bytes given depth"] = bytes_model(occ[level], dfd[level])
    out["level-order bytes given parent popcount, depth"] = bytes_model(occ[level], _combine(ppc, dfd)[level])
    return out


# --- attributes ----------------------------------------------------------------------------------------------------


def earlier_neighbours(positions: np.ndarray, count: int = 4) -> np.ndarray:
    """(N, count) indices of the nearest splats with a smaller index (of the :data:`NEIGHBOURS` nearest; −1 where
    fewer), column 0 falling back to the previous splat."""
    from scipy.spatial import cKDTree

    n = positions.shape[0]
    k = min(NEIGHBOURS + 1, n)
    _, idx = cKDTree(positions.astype(np.float64)).query(positions.astype(np.float64), k=k)
    idx = idx.reshape(n, k)
    valid = idx < np.arange(n)[:, None]
    rank = np.cumsum(valid, axis=1)
    out = np.full((n, count), -1, np.int64)
    for r in range(count):
        hit = valid & (rank == r + 1)
        has = hit.any(axis=1)
        out[has, r] = idx[has, hit[has].argmax(axis=1)]
    out[:, 0] = np.where(out[:, 0] < 0, np.arange(n) - 1, out[:, 0])
    assert (out < np.arange(n)[:, None]).all()
    return out


def _at(x: np.ndarray, j: np.ndarray) -> np.ndarray:
    """x[j] with 0 where j < 0 (the decoder's default for a missing reference)."""
    return np.where(j >= 0, x[np.maximum(j, 0)], 0)


def magnitude_class(v: np.ndarray, cap: int = 3) -> np.ndarray:
    """Signed magnitude class: 0 ↦ cap, ±1 ↦ cap ± 1, ±2..3 ↦ cap ± 2, … capped at ±cap."""
    a = np.abs(v)
    m = np.where(a == 0, 0, np.minimum(np.floor(np.log2(np.maximum(a, 1))).astype(np.int64) + 1, cap))
    return cap + np.sign(v) * m


class Bucketer:
    """Context buckets of a component's values: per-component quantile edges (side bits counted) or, for AC,
    signed magnitude classes (nothing to send)."""

    def __init__(self, values: np.ndarray, kind: str, buckets: int = BUCKETS) -> None:
        self.kind = kind
        self.edges = []
        self.side_bits = 0.0
        if kind == "quantile":
            for c in range(values.shape[1]):
                e = np.unique(np.quantile(values[:, c], np.linspace(0, 1, buckets + 1)[1:-1], method="lower"))
                self.edges.append(e)
                self.side_bits += EDGE_SIDE_BITS * e.size

    def __call__(self, v: np.ndarray, c: int, valid: np.ndarray | None = None) -> np.ndarray:
        b = np.searchsorted(self.edges[c], v, side="right") if self.kind == "quantile" else magnitude_class(v)
        b = np.asarray(b, np.int64) + 1
        return b if valid is None else np.where(valid, b, 0)


def attribute_models(x: np.ndarray, nbrs: np.ndarray, cls: str) -> dict[str, tuple[float, str]]:
    """Ideal code lengths (bits, coder) of an (N, C) attribute under the context models (see the docstring)."""
    n, comps = x.shape
    idx = np.arange(n)
    prev = idx - 1
    nb = nbrs[:, 0]
    bucket = Bucketer(x, "magnitude" if cls == "ac" else "quantile")
    bucket4 = Bucketer(x, "magnitude" if cls == "ac" else "quantile", 4)
    ac = cls == "ac"

    def run(symbols: Callable[[int], np.ndarray], context: Callable[[int], np.ndarray], side: float = 0.0,
            rows: np.ndarray | None = None, tables: np.ndarray | None = None) -> tuple[float, str]:
        """Code length with one set of tables per component (``tables``: per component, its table group)."""
        calls.append((symbols, context, side, rows, tables))
        sym = np.stack([symbols(c) for c in range(comps)], axis=1)
        feature = np.stack([context(c) for c in range(comps)], axis=1)
        group = np.arange(comps) if tables is None else tables
        ctx = _combine(np.broadcast_to(group, (n, comps)).reshape(-1), feature.reshape(-1))
        ctx = ctx.reshape(n, comps)
        if rows is not None:
            sym, ctx = sym[rows], ctx[rows]
        b, how = value_bits(sym.reshape(-1), ctx.reshape(-1))  # splat-major: the decoder's order
        return b + side, how

    def earlier_comp(c: int) -> int:
        """The component of this splat the model conditions component c on (−1: none)."""
        if ac:
            return c - 3 if c >= 3 else -1
        return c - 1

    def own(c: int, bk: Bucketer) -> np.ndarray:
        e = earlier_comp(c)
        return bk(x[:, e], e) if e >= 0 else np.zeros(n, np.int64)

    calls: list[tuple] = []  # the arguments of every model, in the order of ``out``
    zeros = np.zeros(n, np.int64)
    out = {
        "adaptive order 0": run(lambda c: x[:, c], lambda c: zeros),
        "(a) given previous splat's value": run(lambda c: x[:, c], lambda c: bucket(_at(x[:, c], prev), c, prev >= 0),
                                            bucket.side_bits),
        "(a) previous splat's value as predictor": run(lambda c: x[:, c] - _at(x[:, c], prev), lambda c: zeros),
        "(b) given nearest earlier splat's value": run(lambda c: x[:, c],
                                                   lambda c: bucket(_at(x[:, c], nb), c, nb >= 0), bucket.side_bits),
        "(b) nearest earlier splat as predictor": run(lambda c: x[:, c] - _at(x[:, c], nb), lambda c: zeros),
    }
    have = (nbrs >= 0).sum(axis=1)

    def mean_pred(c: int) -> np.ndarray:
        vals = np.where(nbrs >= 0, x[np.maximum(nbrs, 0), c], 0)
        return np.floor(0.5 + vals.sum(axis=1) / np.maximum(have, 1)).astype(np.int64)

    def spread(c: int) -> np.ndarray:
        vals = np.where(nbrs >= 0, x[np.maximum(nbrs, 0), c], 0)
        hi = np.where(have > 0, np.where(nbrs >= 0, vals, np.iinfo(np.int64).min).max(axis=1), 0)
        lo = np.where(have > 0, np.where(nbrs >= 0, vals, np.iinfo(np.int64).max).min(axis=1), 0)
        return np.where(have > 0, magnitude_class(hi - lo, 4), 0)

    out["(b) mean of 4 nearest earlier as predictor, given their spread"] = run(lambda c: x[:, c] - mean_pred(c),
                                                                                spread)
    if comps > 1:
        out["(c) given own earlier component"] = run(lambda c: x[:, c], lambda c: own(c, bucket), bucket.side_bits)
        out["(b)+(c) given nearest's value, own earlier component"] = run(
            lambda c: x[:, c], lambda c: _combine(bucket4(_at(x[:, c], nb), c, nb >= 0), own(c, bucket4)),
            bucket4.side_bits)
        out["(b) predictor + (c) given spread, own earlier residual class"] = run(
            lambda c: x[:, c] - mean_pred(c),
            lambda c: _combine(spread(c), magnitude_class(x[:, earlier_comp(c)] - mean_pred(earlier_comp(c)))
                               if earlier_comp(c) >= 0 else zeros))
    out["(a)+(b) given previous's value, nearest's value"] = run(
        lambda c: x[:, c], lambda c: _combine(bucket4(_at(x[:, c], prev), c, prev >= 0),
                                              bucket4(_at(x[:, c], nb), c, nb >= 0)), bucket4.side_bits)
    if ac:
        nz = x != 0
        nnz_before = np.cumsum(nz, axis=1) - nz
        chan_prev = [magnitude_class(x[:, c - 1]) if c % 3 else zeros for c in range(comps)]
        out["(c) AC given previous coefficient, previous channel, non-zeros so far"] = run(
            lambda c: x[:, c], lambda c: _combine(own(c, bucket), chan_prev[c], np.minimum(nnz_before[:, c], 3)))
        out["(b)+(c) AC given nearest's value, previous coefficient, previous channel, non-zeros so far"] = run(
            lambda c: x[:, c], lambda c: _combine(bucket(_at(x[:, c], nb), c, nb >= 0), own(c, bucket),
                                                  chan_prev[c], np.minimum(nnz_before[:, c], 3)))
        flag = nz.any(axis=1).astype(np.int64)
        flag_bits = min(kt_bits(flag, _at(flag, nb) + 2 * (nb >= 0), 2, a) for a in ALPHAS)
        b, how = run(lambda c: x[:, c], lambda c: _combine(bucket(_at(x[:, c], nb), c, nb >= 0), own(c, bucket),
                                                           chan_prev[c], np.minimum(nnz_before[:, c], 3)),
                     rows=flag.astype(bool))
        out["AC all-zero flag given nearest's flag, then (b)+(c) AC on the non-zero vectors"] = (b + flag_bits, how)
        band = np.array([1 if c // 3 < 3 else 2 if c // 3 < 8 else 3 for c in range(comps)])
        shared = 3 * band + np.arange(comps) % 3  # one table per SH band and channel
        out["AC tables per band and channel, order 0"] = run(lambda c: x[:, c], lambda c: zeros, tables=shared)
        out["(b) AC per band and channel given nearest's value"] = run(
            lambda c: x[:, c], lambda c: bucket(_at(x[:, c], nb), c, nb >= 0), tables=shared)
        out["(c) AC per band and channel given previous coefficient, non-zeros so far"] = run(
            lambda c: x[:, c], lambda c: _combine(own(c, bucket), np.minimum(nnz_before[:, c], 3)), tables=shared)
        out["(b)+(c) AC per band and channel given nearest's value, previous coefficient, previous channel"] = run(
            lambda c: x[:, c], lambda c: _combine(bucket(_at(x[:, c], nb), c, nb >= 0), own(c, bucket),
                                                  chan_prev[c]), tables=shared)
        mag_nb = [np.abs(_at(x[:, c], nb)) for c in range(comps)]
        out["(b)+(c) AC per band and channel given nearest's magnitude class, non-zeros so far"] = run(
            lambda c: x[:, c], lambda c: _combine(np.minimum(mag_nb[c], 3), np.minimum(nnz_before[:, c], 3)),
            tables=shared)
    assert len(calls) == len(out)
    sig: Callable[[np.ndarray], float] | None = None
    if ac:
        def sig(rows: np.ndarray) -> float:
            """AC as significance bits, given the component, the nearest earlier splat's significance and this
            splat's previous channel's and previous coefficient's, then the non-zero values given the SH band, the
            channel and the nearest's magnitude class: on the splats ``rows``."""
            ctx_bits = np.stack([_combine(np.full(n, c), _at(nz[:, c], nb) + 2 * (nb < 0),
                                          nz[:, c - 1] if c % 3 else zeros,
                                          nz[:, c - 3] if c >= 3 else zeros + 2 * (c < 3)) for c in range(comps)], 1)
            bits = min(kt_bits(nz[rows].astype(np.int64), ctx_bits[rows], 2, a_, lim) for a_ in ALPHAS
                       for lim in HALVE_LIMITS)
            vctx = np.stack([_combine(np.full(n, shared[c]), np.minimum(mag_nb[c], 3)) for c in range(comps)], 1)
            keep = nz & rows[:, None]
            return bits + value_bits(x[keep], vctx[keep])[0]

        out["AC significance bits given nearest's and own earlier significance, then non-zero values"] = \
            (sig(np.ones(n, bool)), "binary + value KT")
    # match: the splat's whole vector equals the previous splat's or one of the 4 nearest earlier ones' (cloned
    # splats keep their parent's values): the index of the first equal candidate (0: none), then the best models
    # on the unmatched splats
    cands = np.concatenate([prev[:, None], nbrs], axis=1)
    match = np.zeros(n, np.int64)
    for r in range(cands.shape[1] - 1, -1, -1):
        j = cands[:, r]
        equal = (j >= 0) & (x[np.maximum(j, 0)] == x).all(axis=1)
        match = np.where(equal, r + 1, match)
    prev_match = _at(match, prev) > 0
    same = (nb >= 0) & (prev >= 0) & (x[np.maximum(nb, 0)] == x[np.maximum(prev, 0)]).all(axis=1)
    match_bits = min(kt_bits(match, _combine(prev_match, same), cands.shape[1] + 1, a) for a in ALPHAS)
    modelled = list(out.items())[:len(calls)]
    ranked = sorted((v[0], name, spec) for (name, v), spec in zip(modelled, calls, strict=True) if spec[3] is None)
    if sig is not None:
        out[f"match ({100 * (match > 0).mean():.0f} %), else AC significance bits, then non-zero values"] = \
            (sig(match == 0) + match_bits, "binary + value KT")
    for _, name, (symbols, context, side, _, tables) in ranked[:3]:
        b, how = run(symbols, context, side, match == 0, tables)
        out[f"match (previous or 4 nearest earlier: {100 * (match > 0).mean():.0f} %), else {name}"] = \
            (b + match_bits, how)
    return out


def ac_statistics(x: np.ndarray) -> dict[str, float]:
    """All-zero AC vectors and the zero/non-zero pattern against the values (bits per splat, order 0)."""
    n = x.shape[0]
    nz = x != 0
    mask_bits = order0_bits_per_component(nz.astype(np.int64))
    value_bits_ = sum(order0_bits(x[nz[:, c], c]) for c in range(x.shape[1]))
    return {"all_zero_fraction": float((~nz.any(axis=1)).mean()), "zero_fraction": float((~nz).mean()),
            "pattern_bits_per_splat": mask_bits / n, "nonzero_values_bits_per_splat": value_bits_ / n,
            "order0_bits_per_splat": order0_bits_per_component(x) / n}


# --- the study -----------------------------------------------------------------------------------------------------


def study(s: Scene) -> dict:
    n = s.num_splats
    rows: dict[str, dict] = {}
    models: dict[str, dict[str, dict]] = {}
    # position: octree + splats per leaf
    tree = octree_models(s)
    occ_stream = octree.to_level_order(s.occupancy) if s.level_order else s.occupancy
    leaf0 = order0_bits(s.leaf_extra)
    leaf_adaptive = value_bits(s.leaf_extra, None)[0]
    best_tree = min(tree, key=tree.get)
    models["position"] = {k: {"bits_per_splat": (v + leaf_adaptive) / n, "coder": "binary/256-symbol KT"}
                          for k, v in tree.items()}
    rows["position"] = {"zstd": 8 * sum(s.zstd_bytes[i] for i in STREAM_OF_CLASS["position"]) / n,
                        "order0": (order0_bits(occ_stream) + leaf0) / n,
                        "model": (tree[best_tree] + leaf_adaptive) / n, "best_model": best_tree,
                        "octree_nodes": int(s.occupancy.size), "leaf_count_order0": leaf0 / n}
    nbrs = earlier_neighbours(s.positions)
    for k, cls in enumerate(ATTRIBUTES, start=2):
        x = s.values[cls].reshape(n, -1)
        res = attribute_models(x, nbrs, cls)
        models[cls] = {name: {"bits_per_splat": b / n, "coder": how} for name, (b, how) in res.items()}
        best = min(res, key=lambda m: res[m][0])
        rows[cls] = {"zstd": 8 * s.zstd_bytes[k] / n, "order0": order0_bits_per_component(s.stored[cls]) / n,
                     "model": res[best][0] / n, "best_model": best}
    for row in rows.values():
        row["best"] = min(row["order0"], row["model"])
    totals = {key: sum(r[key] for r in rows.values()) for key in ("zstd", "order0", "model", "best")}
    return {"splats": n, "file_bytes": s.file_bytes, "header_bytes": s.header_bytes, "rows": rows,
            "totals": totals, "models": models, "ac": ac_statistics(s.values["ac"].reshape(n, -1))}


def scene_markdown(name: str, r: dict) -> str:
    n = r["splats"]
    lines = [f"### {name}: {n:,} splats, {r['file_bytes']:,} B ({8 * r['file_bytes'] / n:.2f} bits/splat with the "
             f"{r['header_bytes']} B header)", "",
             "| class | zstd today | order-0 | best context model | best of 2, 3 | saving vs zstd | model |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for cls, row in r["rows"].items():
        lines.append(f"| {cls} | {row['zstd']:.3f} | {row['order0']:.3f} | {row['model']:.3f} | {row['best']:.3f} | "
                     f"{row['zstd'] - row['best']:.3f} | {row['best_model']} |")
    t = r["totals"]
    lines.append(f"| **total** | {t['zstd']:.3f} | {t['order0']:.3f} | {t['model']:.3f} | {t['best']:.3f} | "
                 f"{t['zstd'] - t['best']:.3f} ({100 * (1 - t['best'] / t['zstd']):.1f} %) | |")
    a = r["ac"]
    lines += ["", f"AC: {100 * a['all_zero_fraction']:.1f} % of the splats have an all-zero AC vector, "
              f"{100 * a['zero_fraction']:.1f} % of the coefficients are 0; order 0: pattern "
              f"{a['pattern_bits_per_splat']:.3f} + non-zero values {a['nonzero_values_bits_per_splat']:.3f} "
              f"bits/splat (joint {a['order0_bits_per_splat']:.3f})", "",
              "| class | model | bits/splat | coder |", "|---|---|---:|---|"]
    for cls, ms in r["models"].items():
        for m, v in sorted(ms.items(), key=lambda kv: kv[1]["bits_per_splat"]):
            lines.append(f"| {cls} | {m} | {v['bits_per_splat']:.3f} | {v['coder']} |")
    return "\n".join(lines) + "\n"


def markdown(results: dict) -> str:
    """The tables of every scene of a results file's ``results``."""
    return "\n".join(scene_markdown(name, r) for name, r in results["scenes"].items())


def smoke_scene() -> Scene:
    from splatpress.app.example import example_scene

    return scene_of_bytes(codec.encode(example_scene(1500, seed=1)), "generated 1,500 splats")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", nargs="+", type=Path, help=".ply models (encoded at the default parameters) or "
                                                               ".splatpress files (default: the trained scene)")
    parser.add_argument("--smoke", action="store_true", help="self-check, then a generated 1,500-splat scene")
    args = parser.parse_args()
    self_check()
    if args.smoke:
        scenes = [smoke_scene]
    else:
        files = args.files or ([TRAINED] if TRAINED.is_file() else [])
        missing = [f for f in files if not f.is_file()]
        for f in missing:
            print(f"skipping {f}: not found")
        scenes = [lambda f=f: load_scene(f) for f in files if f.is_file()]
    report = {}
    for make in scenes:
        s = make()
        report[s.name] = study(s)
        print(scene_markdown(s.name, report[s.name]))
    inputs = [relative(f) for f in args.files] if args.files and not args.smoke else None
    results = {"inputs": inputs, "scenes": report}
    path = write_results("entropy_study", results, markdown(results), smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
