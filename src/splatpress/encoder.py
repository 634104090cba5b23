"""The encoder's order of steps (thesis 8.4, Fig. 8.1) and what each step costs and saves (Table 8.2's ablation).

1. most of the culling iterations (chapter 6), which make every later step faster, then scale compensation
   (:mod:`splatpress.stages.scale_fit`, beyond the thesis: one log-scale offset for the splats left, fitted on the
   references) and colour compensation (:mod:`splatpress.stages.colour_fit`: the least-squares base colours for the
   geometry left);
2. quantize and de-quantize every attribute but the lighting coefficients (Eq. 8.2), so that compaction sees the
   representation the decoder will return — scale, opacity and rotation; positions are quantized once, by the
   octree at serialization, since re-quantizing octree leaf centres would move them again;
3. SH energy compaction (chapter 7), against the cameras of the references;
4. quantize and de-quantize the lighting coefficients;
5. the remaining culling iterations, on this near-final scene;
6. colour compensation again (beyond the thesis), on the scene as the decoder will see it: the base colours that
   best fit the references after the last culling iterations, the compaction and the quantization, quantized
   again;
7. serialization and zstd (8.2, 8.3).

After each step the scene is rendered from the evaluation views (its PSNR), so the report says what each step lost
in dB; with ``EncoderSettings.step_sizes`` it is also encoded (its file size), to say what each step saved in bytes.
That costs an encode per step, and with precision classes a contribution pass over the references for each new set
of splats (the input's, the first culling's), so by default only the file's bytes are measured. Culling's budget is
spread over all the iterations (:func:`splatpress.stages.cull.cull`'s ``budget_iterations``), so splitting them does
not change the first part.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
from tqdm import tqdm

from splatpress.background import background_name, is_white
from splatpress.cameras import Camera, View
from splatpress.codec import Encoded
from splatpress.codec.params import CodecParams
from splatpress.codec.targets import PlyTarget, SplatpressTarget, SpzTarget, Written
from splatpress.defaults import COMPRESS_DMSE_MAX, VERIFY_SHARE, VIEW_FOLDS
from splatpress.evaluate.metrics import psnr
from splatpress.render import render
from splatpress.scene import GaussianScene
from splatpress.stages.colour_fit import ITERATIONS as COLOUR_ITERATIONS
from splatpress.stages.colour_fit import fit_colours
from splatpress.stages.cull import DEFAULT_ITERATIONS, cull
from splatpress.stages.observations import observe_blocks, view_importance
from splatpress.stages.scale_fit import fit_scale_offset, with_scale_offset
from splatpress.stages.sh_fit import DEFAULT_ALPHA, DEFAULT_LAMBDA, ac_zero_fraction, compact
from splatpress.stages.view_map import ViewMap, view_map_for

#: Of the culling iterations, how many run after quantization and compaction (thesis 8.4).
DEFAULT_FINAL_ITERATIONS = 4


@dataclass(frozen=True)
class EncoderSettings:
    """What the encoder runs. ``iterations`` culling passes in all, ``final_iterations`` of them after compaction;
    ``view_folds``: each culling pass after a run's first scores that share of the references in turn;
    ``verify_share``: the share of the next fold's views rendered to verify each batch (0: none, each pass checking
    the batches since its fold's last pass together, :func:`splatpress.stages.cull.cull`)."""

    cull: bool = True
    compensate: bool = True
    compact: bool = True
    iterations: int = DEFAULT_ITERATIONS
    final_iterations: int = DEFAULT_FINAL_ITERATIONS
    dmse_max: float = COMPRESS_DMSE_MAX
    objective: str = "views"
    lam: float = DEFAULT_LAMBDA
    colour_iterations: int = COLOUR_ITERATIONS  # the colour fits' CG iterations at most
    alpha: float = DEFAULT_ALPHA
    codec: CodecParams = field(default_factory=CodecParams)
    view_folds: int = VIEW_FOLDS
    verify_share: float = VERIFY_SHARE
    #: The scale fit's trials render the first of the ``view_folds`` folds (False: every reference view).
    scale_fit_fold: bool = True
    #: Every step's file bytes in the report, each an encode of its own (with precision classes, after a
    #: contribution pass over the references for each new set of splats); False measures only the file's, and the
    #: other steps report None.
    step_sizes: bool = False

    def __post_init__(self) -> None:
        if self.view_folds < 1:
            raise ValueError(f"view folds must be 1 or more, not {self.view_folds}")
        if not 0.0 <= self.verify_share <= 1.0:
            raise ValueError(f"the verified share of a fold must be in [0, 1], not {self.verify_share}")
        if self.colour_iterations < 0:
            raise ValueError(f"colour iterations must be 0 or more, not {self.colour_iterations}")
        if self.iterations < 0 or not 0 <= self.final_iterations <= self.iterations:
            raise ValueError(f"need 0 <= final iterations ({self.final_iterations}) <= iterations "
                             f"({self.iterations})")


@dataclass
class StepReport:
    """One step: its wall time, the splats and file bytes after it, and the evaluation PSNR after it."""

    name: str
    seconds: float
    splats: int
    bytes: int | None  # None: not measured (``EncoderSettings.step_sizes``)
    psnr: float


@dataclass
class EncodeReport:
    references: str
    evaluation: str
    settings: dict
    steps: list[StepReport] = field(default_factory=list)
    culling: list[dict] = field(default_factory=list)
    class_bytes: dict[str, int] = field(default_factory=dict)
    stream_coders: dict[str, str] = field(default_factory=dict)  # .splatpress: each stream's coder, zstd or context
    ac_zero: dict[str, float] = field(default_factory=dict)
    compensation: dict = field(default_factory=dict)
    colour_compensation: dict = field(default_factory=dict)
    final_colour_compensation: dict = field(default_factory=dict)
    rate_control: dict = field(default_factory=dict)  # :mod:`splatpress.rate_control`: asked, tried, chosen
    rotation_writing: dict = field(default_factory=dict)  # .splatpress: each writing's rotation + scale bytes
    seconds: float = 0.0

    def to_json(self) -> dict:
        return asdict(self)


def evaluation_psnr(scene: GaussianScene, views: Sequence[View], background: np.ndarray | None = None) -> float:
    """The mean PSNR of ``scene``'s renders on ``background`` (None: black; clipped to [0, 1]) against the views'
    images: the report's figure."""
    return float(np.mean([psnr(np.clip(render(scene, cam, background).rgb, 0.0, 1.0), img) for cam, img in views]))


def default_target(position_cameras: Sequence[Camera] | None, params: CodecParams,
                   carry_cameras: Sequence[Camera] | None, iteration: int | None,
                   background: np.ndarray | None, importance_views: ViewMap | None = None,
                   progress: bool = True) -> SplatpressTarget:
    """Our own format, the encoder's target when none is given: positions by ``position_cameras`` (Eq. 8.1), the
    cameras it carries, the model's iteration and the background flag; each splat's precision class from its
    contribution to the cameras of ``importance_views``, measured where those views are (none: one class)."""
    measure = None
    if importance_views is not None and importance_views.views:
        def measure(scene: GaussianScene) -> np.ndarray:
            return view_importance(scene, importance_views, progress)
    return SplatpressTarget(position_cameras, params, carry_cameras, iteration, is_white(background),
                            importance=measure)


def compact_for(target: SplatpressTarget | SpzTarget | PlyTarget, scene: GaussianScene, cameras: Sequence[Camera],
                settings: EncoderSettings, progress: bool = True) -> GaussianScene:
    """SH energy compaction (chapter 7) of ``scene`` against ``cameras``, zeroing what ``target`` quantizes to
    zero: the encoder's compaction step, and the rate control's calibration of it."""
    blocks = observe_blocks(scene, cameras, progress=progress)
    return compact(scene, blocks, lam=settings.lam, alpha=settings.alpha, ac_pf=target.ac_pf)[0]


#: The step names of the encoder's last culling iterations and its final colour fit (:func:`plan_steps`).
FINAL_CULL = "cull (final)"
FINAL_COLOUR = "colour (final)"


def plan_steps(settings: EncoderSettings, target: SplatpressTarget | SpzTarget | PlyTarget,
               after_cull: bool = False) -> list[str]:
    """The names of the steps :class:`Encoder` runs, in order (the module's list; ``after_cull``: the scene is
    already culled, so no culling step, the rest as after it)."""
    compacts = settings.compact and target.compacts
    culling = settings.cull and not after_cull
    culled = (culling and settings.iterations > 0) or after_cull
    steps = ["cull"] if culling and settings.iterations > settings.final_iterations else []
    final = [FINAL_CULL] if culling and settings.final_iterations > 0 else []
    if settings.compensate and culled:
        (steps if steps or after_cull else final).extend(["compensate", "colour"])
    if compacts:
        steps += ["quantize", "compact", "quantize SH"]
    elif target.coarse:  # without compaction, the final refit still sees the format's quantization
        steps += ["quantize", "quantize SH"]
    steps += final
    if settings.compensate and (culled or compacts or target.coarse):
        steps.append(FINAL_COLOUR)
    return steps


class Encoder:
    """One encode's settings, format, views and report, and its steps (:func:`plan_steps`) run one at a time, each
    recorded in the report (time, splats, bytes, evaluation PSNR): :func:`compress_scene` runs them all; the rate
    control (:mod:`splatpress.rate_control`) runs the steps before the final culling once and the rest on each
    cut it tries, from a copy (:meth:`fork`)."""

    def __init__(self, references: Sequence[View], evaluation: Sequence[View],
                 position_cameras: Sequence[Camera] | None, settings: EncoderSettings | None = None,
                 iteration: int | None = None, references_kind: str = "", evaluation_kind: str = "",
                 progress: bool = True, carry_cameras: Sequence[Camera] | None = None,
                 target: SpzTarget | PlyTarget | None = None, background: np.ndarray | None = None,
                 view_map: ViewMap | None = None) -> None:
        self.references, self.evaluation = references, evaluation
        self.settings = settings = settings or EncoderSettings()
        self.progress, self.background, self.view_map = progress, background, view_map
        codec = settings.codec.for_lighting(settings.compact)
        self.target = target or default_target(position_cameras, codec, carry_cameras, iteration,
                                               background, view_map_for(references, view_map), progress)
        self.report = EncodeReport(references_kind, evaluation_kind, {k: v for k, v in asdict(settings).items()})
        self.report.settings["format"] = self.target.name
        self.report.settings["background"] = background_name(background)
        #: With ``defer_sizes``, :meth:`record` keeps each step's scene instead of its bytes, and
        #: :meth:`size_steps` measures them: the rate control defers them on its tries and measures only the kept
        #: one's (a size is an encode of its own).
        self.defer_sizes = False
        self._unsized: list[tuple[int, GaussianScene]] = []

    def fork(self) -> Encoder:
        """A copy whose report goes on apart from this one's (the views, cameras and target are shared)."""
        other = copy.copy(self)
        other.report = copy.deepcopy(self.report)
        other._unsized = list(self._unsized)
        return other

    def record(self, name: str, current: GaussianScene, seconds: float, size: int | None = None,
               psnr: float | None = None, input_scene: bool = False) -> None:
        """A step of the report: ``current``'s test PSNR and, with ``step_sizes``, its bytes in the target format
        (``size`` and ``psnr`` where the caller has just measured them on this scene).

        A set of splats keeps the precision classes of its importance as the step that made it left it (the scene
        a culling step returns; :meth:`SplatpressTarget.scene_importance` measures it once per set), whether or
        not the report sizes that scene: so the file is the same with and without ``step_sizes``. The input's set
        (``input_scene``) is measured where the codec first needs it, which is on the input scene itself when no
        culling changes the set first."""
        if not input_scene and isinstance(self.target, SplatpressTarget):
            self.target.scene_importance(current)
        measured: int | None = size
        if size is None and self.settings.step_sizes:
            if self.defer_sizes:
                self._unsized.append((len(self.report.steps), current))
                measured = -1
            else:
                measured = self.target.size(current)
        self.report.steps.append(StepReport(
            name, seconds, current.num_splats, measured,
            evaluation_psnr(current, self.evaluation, self.background) if psnr is None else psnr))

    def size_steps(self) -> None:
        """The bytes of the steps :meth:`record` deferred (``defer_sizes``), into the report."""
        for index, scene in self._unsized:
            self.report.steps[index].bytes = self.target.size(scene)
        self._unsized = []

    def cull(self, current: GaussianScene, iterations: int, total: int) -> GaussianScene:
        s = self.settings
        out, log = cull(current, self.references, iterations=iterations, dmse_max=s.dmse_max,
                        objective=s.objective, budget_iterations=total, progress=self.progress,
                        background=self.background, view_map=self.view_map, folds=s.view_folds,
                        verify_share=s.verify_share)
        self.report.culling.append(log.summary())
        return out

    def colour_fit(self, current: GaussianScene):
        return fit_colours(current, self.references, self.settings.objective, progress=self.progress,
                           background=self.background, view_map=self.view_map,
                           iterations=self.settings.colour_iterations)

    def run(self, name: str, current: GaussianScene) -> GaussianScene:
        """Step ``name`` of :func:`plan_steps` on ``current``, recorded; returns the scene after it."""
        s, report, target = self.settings, self.report, self.target
        t0 = time.perf_counter()
        if name == "cull":
            current = self.cull(current, s.iterations - s.final_iterations, s.iterations)
            label = f"cull ({s.iterations - s.final_iterations} iterations)"
        elif name == "compensate":
            fit = fit_scale_offset(current, self.references, s.objective, progress=self.progress,
                                   background=self.background, view_map=self.view_map,
                                   folds=s.view_folds if s.scale_fit_fold else 1)
            current = with_scale_offset(current, fit.offset)
            report.compensation = asdict(fit) | {"gain_db": fit.gain_db}
            label = f"scale compensation (log-scale {fit.offset:+.4f})"
        elif name == "colour":
            current, colour = self.colour_fit(current)
            report.colour_compensation = asdict(colour) | {"gain_db": colour.gain_db}
            label = ("colour compensation" + (f" ({colour.iterations} CG iterations)" if colour.accepted
                                              else " (not kept)"))
        elif name == FINAL_COLOUR:
            if isinstance(target, SplatpressTarget) and target.scene_importance(current) is not None:
                # the geometry is final: quantized at each splat's final precision class before the fit sees it
                current = target.quantize(current, ("scale", "opacity", "rotation", "ac"))
            current, colour = self.colour_fit(current)
            current = target.quantize(current, ("dc",))
            report.final_colour_compensation = asdict(colour) | {"gain_db": colour.gain_db}
            label = "final colour compensation" + (f" ({colour.iterations} CG it.)" if colour.accepted
                                                    else " (not kept)")
        elif name == "quantize":
            current = target.quantize(current, ("scale", "opacity", "rotation"))
            label = "quantize scale, opacity, rotation"
        elif name == "compact":
            current = compact_for(target, current, [cam for cam, _ in self.references], s, self.progress)
            label = f"SH compaction (λ {s.lam:g}, α {s.alpha:g})"
        elif name == "quantize SH":
            current = target.quantize(current, ("dc", "ac"))
            label = "quantize SH"
        elif name == FINAL_CULL:
            current = self.cull(current, s.final_iterations, s.final_iterations)
            label = f"cull ({s.final_iterations} final iterations)"
        else:
            raise ValueError(f"no encoder step {name!r}")
        self.record(label, current, time.perf_counter() - t0)
        return current

    def finish(self, current: GaussianScene) -> tuple[Encoded | Written, EncodeReport]:
        """Write ``current`` in the target's format: the file, and the report with its last step."""
        t0 = time.perf_counter()
        encoded = self.target.write(current)
        seconds = time.perf_counter() - t0
        self.report.steps.append(StepReport(self.target.final_step, seconds, current.num_splats, len(encoded.data),
                                            evaluation_psnr(encoded.decoded, self.evaluation, self.background)))
        self.report.class_bytes = self.target.class_bytes(encoded)
        if isinstance(self.target, SplatpressTarget):
            self.report.stream_coders = self.target.stream_coders(encoded)
            self.report.rotation_writing = dict(self.target.rotation_writing)
        ac_pf = self.target.ac_pf
        self.report.ac_zero = ac_zero_fraction(current.sh, ac_pf) if current.sh_degree > 0 and ac_pf else {}
        return encoded, self.report


def compress_scene(scene: GaussianScene, references: Sequence[View],
                   evaluation: Sequence[View], position_cameras: Sequence[Camera] | None,
                   settings: EncoderSettings | None = None, iteration: int | None = None, references_kind: str = "",
                   evaluation_kind: str = "", progress: bool = True,
                   carry_cameras: Sequence[Camera] | None = None,
                   target: SpzTarget | PlyTarget | None = None,
                   after_cull: bool = False,
                   background: np.ndarray | None = None,
                   view_map: ViewMap | None = None) -> tuple[Encoded | Written, EncodeReport]:
    """Run the encoder of thesis 8.4 on ``scene``.

    ``references``: the (camera, image) pairs culling scores against and whose cameras weight the compaction;
    ``evaluation``: the views the report's PSNRs come from (held-out photos, or the references);
    ``position_cameras``: the cameras of Eq. 8.1's l_j^min (None: the codec's extent rule);
    ``carry_cameras``: cameras the file carries (their bytes count in every step's size);
    ``target``: another format to write (:mod:`splatpress.codec.targets`): every quantization is that format's,
    and compaction runs only where it makes that format smaller. None: a ``.splatpress`` file;
    ``after_cull``: ``scene`` is already culled (the rate control's cut): no culling, the rest as after it;
    ``background``: what the references and evaluation images are composited on (None: black,
    :mod:`splatpress.background`): culling, both fits and every PSNR render on it, and a ``.splatpress`` file
    records it;
    ``view_map``: where the passes over ``references`` run — culling's, the scale fit's and the colour fits'
    (:mod:`splatpress.stages.view_map`; None: in this process); the same bytes wherever.
    """
    start = time.perf_counter()
    encoder = Encoder(references, evaluation, position_cameras, settings, iteration, references_kind,
                      evaluation_kind, progress, carry_cameras, target, background, view_map)
    steps = plan_steps(encoder.settings, encoder.target, after_cull)
    scene = encoder.target.prepare(scene)
    bar = tqdm(total=len(steps) + 2, desc="compress", unit="step", disable=not progress)
    encoder.record(encoder.target.input_step, scene, 0.0, input_scene=True)
    bar.update()
    current = scene
    for name in steps:
        current = encoder.run(name, current)
        bar.set_postfix(step=name, splats=current.num_splats)
        bar.update()
    encoded, report = encoder.finish(current)
    bar.update()
    bar.close()
    report.seconds = time.perf_counter() - start
    return encoded, report
