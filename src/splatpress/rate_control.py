"""Rate control (beyond the thesis): the culling depth that meets a file size or a quality loss the user asks for.

The encoder's trade between size and quality is set by ΔMSE_MAX (thesis 6.3), a number no user can ask for. Rate
control turns "at most 2 MB" or "lose at most 0.3 dB" into a cut of a culling run (:class:`CullPath`). The
encoder (thesis 8.4, :mod:`splatpress.encoder`) culls in two parts, most iterations before compensation and
compaction and the last ones after; rate control cuts one of the two:

1. the culling before compaction runs as the encoder's own (its iterations, the budget spread over all of them)
   and the steps after it — compensation, quantization, compaction — run once on its end. The tail (the final
   colour fit and the write) on that scene is the first try, the *junction*: the encoder's file without its last
   culling iterations (not tried for a size below that scene's bytes as it is, which the tail, changing only base
   colours, hardly moves);
2. a target deeper than the junction (a smaller file, or more loss allowed) is cut from a culling run after
   compaction, as the encoder's last iterations are: it starts as those (the settings' ΔMSE_MAX, their budget)
   and, while its end falls short of the target, goes on in stages at twice the ΔMSE_MAX each. A try there costs
   only the tail, and the proxy that ranks its cuts is close to what the tail makes of them: the bytes of the
   cut as it is (quantized and compacted), or the PSNR it loses on the evaluation views;
3. a shallower target (a larger file, or less loss) is cut from the run before compaction, each try running
   compensation and compaction again on the cut; its proxy is the bytes with the AC coefficients zeroed where
   compaction will run, or the PSNR the cut loses;
4. along either run, every prefix of the order in which it removed splats is a candidate: each kept batch in the
   order design 1 chose it (cheapest first), so the scene after each pass, and every point between two, is a cut,
   and the search spends no further scoring pass. A fresh run at a deeper ΔMSE_MAX would reach a given size in
   fewer, larger batches, which the culling approximation (Eq. 6.6) prices worse; going on from the encoder's own
   path keeps its quality for targets near it. A bracketing search (:func:`find_cut`) finds the cut at which the
   proxy meets the aim (the middle of the band the target accepts), corrected by what the tries reached (after
   one, the ratio of final to proxy size or the difference of final to proxy loss; after two on one side of the
   target, the line through them; once two lie on either side, interpolating between them: :func:`_proxy_aim`).
   At most ``MAX_PROBES`` tries run before compaction, ``MAX_LATE_PROBES`` after it; the one kept is the closest
   to the target without passing it, and only its steps' bytes are measured for the report (each is an encode).

The file is never larger, and never loses more, than asked: when no try meets the target, :class:`TargetMissed`
says what the tries reached, and nothing is written.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np

from splatpress.cameras import Camera, View
from splatpress.codec import Encoded
from splatpress.codec.targets import PlyTarget, SpzTarget, Written
from splatpress.encoder import (
    FINAL_COLOUR,
    Encoder,
    EncodeReport,
    EncoderSettings,
    evaluation_psnr,
    plan_steps,
)
from splatpress.errors import SplatpressError
from splatpress.scene import GaussianScene
from splatpress.stages.cull_path import CullPath, find_cut
from splatpress.stages.view_map import ViewMap

#: Tries at most: the junction, then cuts corrected by what the tries reached. A try of the culling after compaction
#: costs only the final colour fit, a fraction of one before it (compensation and compaction again), so more run.
MAX_PROBES = 4
MAX_LATE_PROBES = 6
#: The cut is searched to this fraction of the path (1/CUT_RESOLUTION of its splats): a proxy only ranks cuts,
#: and cuts that close differ by a few splats, far less than a target's band tells apart.
CUT_RESOLUTION = 1024
#: A secant step goes at most this many times the distance between the two probes it is drawn through.
SECANT_REACH = 4.0
#: A size target is reached when the file is at most the target and at least this fraction below it.
SIZE_TOLERANCE = 0.05
#: A loss target is reached when the loss is at most the target and at least this many dB below it.
LOSS_TOLERANCE = 0.05
GOALS = ("size", "loss")
_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "m": 10**6, "mb": 10**6, "g": 10**9, "gb": 10**9,
          "kib": 2**10, "mib": 2**20, "gib": 2**30}


class TargetMissed(SplatpressError):
    """No probe met the target; the message says what they reached."""


def parse_size(text: str) -> int:
    """Bytes from ``"2000000"``, ``"2MB"``, ``"1.5 MiB"``, ``"800kB"`` (k, M, G decimal; KiB, MiB, GiB binary)."""
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([A-Za-z]*)\s*", text)
    unit = match.group(2).lower() if match else ""
    if not match or unit not in _UNITS:
        raise ValueError(f"not a size: {text!r} (give bytes, or a number with kB, MB, GB, KiB, MiB or GiB)")
    value = float(match.group(1)) * _UNITS[unit]
    if not 1 <= value < 2**63:
        raise ValueError(f"not a size: {text!r} (must be at least one byte)")
    return int(value)


@dataclass(frozen=True)
class Goal:
    """What the user asks for: ``size``, the file's bytes at most; ``loss``, the dB of evaluation PSNR lost at most
    (against the input scene on the report's evaluation views; below 0, a gain the colour fits must make).
    ``band`` is how far below the target a file may land: a fraction of the size (default
    :data:`SIZE_TOLERANCE`) or dB (default :data:`LOSS_TOLERANCE`). A narrower band costs more tries; comparing two
    encoders at one size needs one."""

    kind: str
    value: float
    band: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in GOALS:
            raise ValueError(f"a goal is one of {GOALS}, not {self.kind!r}")
        if not math.isfinite(self.value) or (self.kind == "size" and self.value < 1):
            raise ValueError(f"a {self.kind} target must be a finite number"
                             f"{' of at least one byte' if self.kind == 'size' else ' of dB'}, got {self.value!r}")
        if self.band is not None and not (0.0 < self.band < (1.0 if self.kind == "size" else math.inf)):
            raise ValueError(f"a {self.kind} band must be "
                             f"{'a fraction in (0, 1)' if self.kind == 'size' else 'positive dB'}, got {self.band!r}")

    @property
    def tolerance(self) -> float:
        """The band below the target: a fraction of a size, or dB of a loss."""
        if self.band is not None:
            return self.band
        return SIZE_TOLERANCE if self.kind == "size" else LOSS_TOLERANCE

    @property
    def aim(self) -> float:
        """The middle of the band the target accepts: what the proxy is asked to meet."""
        if self.kind == "size":
            return self.value * (1.0 - self.tolerance / 2)
        return self.value - self.tolerance / 2

    def met(self, reached: float) -> bool:
        return reached <= self.value

    def close(self, reached: float) -> bool:
        """Met and within the band below the target."""
        low = self.value * (1.0 - self.tolerance) if self.kind == "size" else self.value - self.tolerance
        return low <= reached <= self.value

    def beyond(self, reached: float) -> bool:
        """Whether the target lies deeper along the culling than a file that reached ``reached``: that file is
        too large, or lost less than the target allows."""
        return reached > self.value if self.kind == "size" else reached <= self.value

    def show(self, x: float) -> str:
        return f"{x:,.0f} bytes" if self.kind == "size" else f"{x:.3f} dB"


@dataclass
class Probe:
    """One tail: the cut (splats removed, a prefix of the culling order), its proxy and what the file reached."""

    cut: int
    splats: int
    proxy: float
    reached: float  # the file's bytes, or the dB it lost
    bytes: int
    psnr: float
    seconds: float
    after_compaction: bool = False  # the cut is of the culling run after compaction (else of the one before)


class _Search:
    """The probes of one goal along one path: the proxy of each cut (memoised), the cut for a proxy aim, and the
    correction from the probes run so far (:func:`_proxy_aim`)."""

    def __init__(self, goal: Goal, path: CullPath, proxy: Callable[[GaussianScene], float], deepens: bool,
                 progress: bool) -> None:
        self.goal, self.path, self.measure, self.deepens, self.progress = goal, path, proxy, deepens, progress
        self.proxies: dict[int, float] = {}
        self.probes: list[Probe] = []

    def proxy(self, r: int) -> float:
        if r not in self.proxies:
            self.proxies[r] = self.measure(self.path.cut(r))
        return self.proxies[r]

    def meets(self, aim: float) -> Callable[[int], bool]:
        size = self.goal.kind == "size"
        return lambda r: (self.proxy(r) <= aim) if size else (self.proxy(r) >= aim)

    def next_cut(self) -> int | None:
        """The cut to try next: where the proxy meets the aim the probes so far give (deepening the path first
        when its end falls short); None when a cut that close was tried already (the probes cannot tell more)."""
        aim = _proxy_aim(self.goal, self.probes, self.correction())
        if self.deepens:
            self.path.deepen(self.meets(aim))
        resolution = max(1, self.path.deepest // CUT_RESOLUTION)
        r = find_cut(self.proxy, self.path.deepest, aim, self.goal.kind == "size", self.progress, self.proxies,
                     resolution)
        return None if any(abs(p.cut - r) < resolution for p in self.probes) else r

    def correction(self) -> float:
        """What the tail did to the proxy at the last probe: a ratio (size) or a difference (loss); before any
        probe, none (1 or 0)."""
        size = self.goal.kind == "size"
        if not self.probes:
            return 1.0 if size else 0.0
        last = self.probes[-1]
        return last.reached / last.proxy if size else last.reached - last.proxy


def compress_to_goal(scene: GaussianScene, references: Sequence[View], evaluation: Sequence[View],
                     position_cameras: Sequence[Camera] | None, goal: Goal,
                     settings: EncoderSettings | None = None, iteration: int | None = None,
                     references_kind: str = "", evaluation_kind: str = "", progress: bool = True,
                     carry_cameras: Sequence[Camera] | None = None,
                     target: SpzTarget | PlyTarget | None = None,
                     background: np.ndarray | None = None,
                     view_map: ViewMap | None = None) -> tuple[Encoded | Written, EncodeReport]:
    """The encoder (:func:`splatpress.encoder.compress_scene`, same arguments) at the cut of the culling runs that
    meets ``goal``; raises :class:`TargetMissed` when none of the probes does. The report is the kept probe's: its
    culling steps are the runs cut there, and ``rate_control`` says what was asked, tried, chosen and reached."""
    settings = settings or EncoderSettings()
    if not settings.cull or settings.iterations < 1:
        raise ValueError("a size or loss target needs culling (at least one iteration)")
    start = time.perf_counter()
    encoder = Encoder(references, evaluation, position_cameras, settings, iteration, references_kind,
                      evaluation_kind, progress, carry_cameras, target, background, view_map)
    target = encoder.target
    scene = target.prepare(scene)
    base_psnr = evaluation_psnr(scene, evaluation, background)
    base_bytes = target.size(scene)
    encoder.record(target.input_step, scene, 0.0, base_bytes, base_psnr, input_scene=True)
    size_goal = goal.kind == "size"
    steps = plan_steps(settings, target, after_cull=True)
    tail = steps[-1:] if steps and steps[-1] == FINAL_COLOUR else []
    front = steps[: len(steps) - len(tail)]
    compacts = "compact" in front and scene.sh_degree > 0

    # what the proxies measured on each cut, by path and splat count (a cut's count is its own on its path), so
    # that recording a tried cut does not measure it again
    psnrs: dict[tuple[str, int], float] = {}
    sizes: dict[tuple[str, int], int] = {}

    def loss(cut: GaussianScene, path: str) -> float:
        psnrs[path, cut.num_splats] = evaluation_psnr(cut, evaluation, background)
        return base_psnr - psnrs[path, cut.num_splats]

    def early_proxy(cut: GaussianScene) -> float:
        """Bytes with the AC coefficients zeroed where compaction will run (it keeps a scene-dependent share of
        them, which the probes' ratio corrects), or the dB the cut loses."""
        if not size_goal:
            return loss(cut, "early")
        if compacts:
            cut.sh[:, 1:] = 0.0  # a cut is a fresh copy
        return float(target.size(cut))

    def late_proxy(cut: GaussianScene) -> float:
        """The cut's bytes as they are (quantized and compacted), or the dB it loses: only the tail is to come."""
        if not size_goal:
            return loss(cut, "late")
        sizes["late", cut.num_splats] = target.size(cut)
        return float(sizes["late", cut.num_splats])

    def record_cut(enc: Encoder, name: str, cut: GaussianScene, path: str, seconds: float) -> None:
        enc.record(name, cut, seconds, sizes.get((path, cut.num_splats)), psnrs.get((path, cut.num_splats)))

    # 1. the encoder's culling before compaction, and the steps after it on its end, once
    early = CullPath(scene, references, settings.iterations - settings.final_iterations, settings.dmse_max,
                     settings.iterations, settings.objective, progress, background, view_map, settings.view_folds,
                     settings.verify_share)
    early_search = _Search(goal, early, early_proxy, False, progress)
    probes: list[Probe] = []
    kept: tuple[Encoded | Written, EncodeReport, Probe, Encoder] | None = None

    def front_at(r: int) -> tuple[Encoder, GaussianScene]:
        enc = encoder.fork()
        current = early.cut(r)
        record_cut(enc, f"cull (cut at {current.num_splats:,} splats)", current, "early", early.seconds)
        for name in front:
            current = enc.run(name, current)
        return enc, current

    def finish(enc: Encoder, current: GaussianScene, r: int, proxy: float, after: bool, t0: float) -> Probe:
        """The tail on a try: its steps' bytes are measured only if it is the one kept (:meth:`Encoder.size_steps`);
        its file's bytes, what the goal is checked against, always."""
        nonlocal kept
        enc.defer_sizes = True
        for name in tail:
            current = enc.run(name, current)
        written, report = enc.finish(current)
        last = report.steps[-1]
        reached = float(last.bytes) if size_goal else base_psnr - last.psnr
        probe = Probe(r, current.num_splats, proxy, reached, last.bytes, last.psnr, time.perf_counter() - t0, after)
        probes.append(probe)
        if goal.met(reached) and (kept is None or reached > kept[2].reached):
            kept = (written, report, probe, enc)
        return probe

    # 2. the junction: the tail on that end, with no culling after compaction. A size target below the bytes of
    # that scene as it is lies deeper without trying it: the tail changes only base colours (a DC stream's bytes)
    t0 = time.perf_counter()
    end = early.order.size
    front_encoder, compacted = front_at(end)
    deeper = size_goal and late_proxy(compacted) > goal.value
    junction: Probe | None = None
    if not deeper:
        junction = finish(front_encoder.fork(), compacted, end, early_search.proxy(end), False, t0)
        early_search.probes.append(junction)
        deeper = not goal.close(junction.reached) and goal.beyond(junction.reached)
    # 3. deeper than the junction (a smaller file, or more loss allowed): cut a culling run after compaction, where
    # a try costs only the tail; shallower: cut the run before it, each try compacting again
    late: CullPath | None = None
    search = early_search
    if deeper:
        late = CullPath(compacted, references, settings.final_iterations, settings.dmse_max,
                        settings.final_iterations, settings.objective, progress, background, view_map,
                        settings.view_folds, settings.verify_share)
        search = _Search(goal, late, late_proxy, True, progress)
        if junction is not None:
            search.probes.append(replace(junction, cut=0, proxy=search.proxy(0), after_compaction=True))
    most = MAX_PROBES if late is None else MAX_LATE_PROBES
    while not (search.probes and goal.close(search.probes[-1].reached)) and len(probes) < most:
        r = search.next_cut()
        if r is None:
            break
        t0 = time.perf_counter()
        if late is None:
            probe = finish(*front_at(r), r, search.proxy(r), False, t0)
        else:
            enc = front_encoder.fork()
            enc.defer_sizes = True
            current = late.cut(r)
            record_cut(enc, f"cull (after compaction, cut at {current.num_splats:,} splats)", current, "late",
                       late.seconds)
            probe = finish(enc, current, r, search.proxy(r), True, t0)
        search.probes.append(probe)
    paths = [early] if late is None else [early, late]
    summary = {"goal": goal.kind, "target": goal.value, "input_psnr": base_psnr, "input_bytes": base_bytes,
               "order": int(sum(p.order.size for p in paths)), "deepest_dmse_max": paths[-1].dmse_max,
               "stages": 0 if late is None else late.stages, "after_compaction": late is not None,
               "cull_seconds": sum(p.seconds for p in paths),
               "culling_runs": [rep for p in paths for rep in p.reports], "probes": [asdict(p) for p in probes]}
    if kept is None:
        if not probes:
            raise TargetMissed(f"cannot reach {goal.show(goal.value)}: no cut was tried")
        small = min(probes, key=lambda p: p.reached)
        at_end = late is not None and small.after_compaction and small.cut >= late.deepest
        raise TargetMissed(_missed_message(goal, probes, scene.num_splats, paths[-1].dmse_max, at_end))
    encoded, report, chosen, kept_encoder = kept
    kept_encoder.size_steps()
    if chosen.after_compaction:
        report.culling = summary["culling_runs"]
    else:
        report.culling = early.reports
        report.settings["final_iterations"] = 0
    report.rate_control = summary | {"chosen": probes.index(chosen), "reached": chosen.reached,
                                     "close": goal.close(chosen.reached)}
    report.seconds = time.perf_counter() - start
    return encoded, report


def _proxy_aim(goal: Goal, probes: list[Probe], correct: float) -> float:
    """The proxy value to aim the next cut at. What a file reaches rises with its proxy (both fall with the cut
    for a size, both rise for a loss), so once one probe lies below the aim and another above it, the aim is
    between them: the point where the line through the nearest two (proxy → reached) meets it (regula falsi,
    which never leaves the bracket). Before that, the line through the last two probes (a secant) extrapolates
    to the aim, at most ``SECANT_REACH`` times as far past the last as the two lie apart: what the tail recovers
    varies along the path, so a line through two nearby probes can point far beyond what they tell. With one
    probe, or two whose line does not rise, the last probe's correction (a ratio for size, a difference for
    loss) moves from it by what it reached."""
    below = [p for p in probes if p.reached <= goal.aim]
    above = [p for p in probes if p.reached > goal.aim]
    if below and above:
        lo = max(below, key=lambda p: p.reached)
        hi = min(above, key=lambda p: p.reached)
        if hi.reached > lo.reached and hi.proxy != lo.proxy:
            return lo.proxy + (goal.aim - lo.reached) * (hi.proxy - lo.proxy) / (hi.reached - lo.reached)
        return 0.5 * (lo.proxy + hi.proxy)
    if len(probes) >= 2:
        a, b = probes[-2], probes[-1]
        span = b.proxy - a.proxy
        if span != 0.0 and (b.reached - a.reached) / span > 0.0:
            step = (goal.aim - b.reached) * span / (b.reached - a.reached)
            reach = SECANT_REACH * abs(span)
            return b.proxy + max(-reach, min(reach, step))
    return goal.aim / correct if goal.kind == "size" else goal.aim - correct


def _missed_message(goal: Goal, probes: list[Probe], splats: int, depth: float, at_end: bool) -> str:
    if goal.kind == "size":
        small = min(probes, key=lambda p: p.reached)
        where = (f"the deepest cut of culling at ΔMSE_MAX {depth:g}" if at_end
                 else f"the smallest of {len(probes)} tries")
        advice = "ask for more" if small.splats == 1 else "ask for more, or cull deeper with a larger --dmse-max"
        return (f"cannot reach {goal.show(goal.value)}: {where} gave {goal.show(small.reached)} with "
                f"{small.splats:,} of {splats:,} splats; {advice}")
    low = min(probes, key=lambda p: p.reached)
    return (f"cannot lose as little as {goal.show(goal.value)}: the least lossy of {len(probes)} tries lost "
            f"{goal.show(low.reached)} ({low.splats:,} of {splats:,} splats kept); ask for a larger loss, or "
            f"compress without compaction (--no-compact)")
