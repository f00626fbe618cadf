"""``EvalOptions``: every option of ``zjhvo eval``, checked on construction.

This module imports nothing heavy (the command line reads ``EvalOptions``' defaults before any
command runs): the choices that live in ``frames``, ``metrics`` and ``presets``, which load
numpy, are read from them when an ``EvalOptions`` is checked, and ``PRESET_CHOICES`` on first use.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ProfileError

ALIGNS = ("se3", "sim3", "se2", "4dof", "none")
#: how the plots and tables name an alignment (``none``: unaligned)
ALIGN_LABELS = {"se3": "SE(3)", "sim3": "Sim(3)", "se2": "SE(2)", "4dof": "4-DoF"}
#: the metric sets of ``zjhvo eval --metrics``: ``default`` (the report as it is), ``bevodom2``
#: (the report plus, per sequence and in ``mean``, BEV-ODOM2's released figures)
METRIC_SETS = ("default", "bevodom2")
RPE_UNITS = ("m", "frames")
MIN_SEGMENTS = 10  # fewer RTE/RRE segments than this give a warning


def _preset_choices() -> tuple[str, ...]:
    from .presets import PRESETS

    return ("auto", *PRESETS)


def __getattr__(name: str) -> tuple[str, ...]:
    """``PRESET_CHOICES``: ``auto`` and the presets' names (``presets`` loaded on first use)."""
    if name == "PRESET_CHOICES":
        return _preset_choices()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _bad(what: str, hint: str) -> None:
    raise ProfileError(f"eval option {what}", hint=hint)


@dataclass(frozen=True, slots=True)
class EvalOptions:
    """Options of ``evaluate`` (checked on construction).

    ``preset``: a dataset of the paper (``kitti``, ``oxford``, ``nclt``: 100..800 m; ``zjhvo``:
    10..80 m; each with its dead-reckoning ceiling, see ``presets``), ``short`` (10..80 m, no
    ceiling) or ``auto`` (``kitti`` when every ground truth is longer than 100 m, else
    ``short``); ``lengths_m`` overrides the segment lengths.
    ``frame``: the frame of the prediction files (``auto``: told from their motion; ``ego``;
    ``camera``; ``gt``: the dataset's ground-truth body of a converted sequence; see ``frames``).
    ``score_frame``: against a converted sequence, ``ego`` (DESIGN's default) scores in its ego
    frame; ``gt`` scores RTE, RRE, ATE and RPE in the body its dataset publishes its ground truth
    in (KITTI's camera 0, NCLT's body, Oxford's INS), so KITTI's figures are the devkit's on
    ``poses/NN.txt``. SE(2) ATE and the lateral error are always in the ego frame (z up).
    ``align``: the alignment of ``ate_m`` (the table's ATE) and of the plots.
    ``rpe_pairs``: whose path the RPE pairs are taken on (``estimate``: evo's default).
    ``min_coverage``: a sequence whose prediction covers less of its ground truth fails. For two
    trajectory files (no converted sequence) the estimate's coverage of its own poses decides,
    and its coverage of the ground truth's span only warns, unless ``gt_span_fails`` (the CLI
    sets it when ``--min-coverage`` is given).
    ``kitti_arithmetic``: ``devkit`` (float32 steps, as the C++ devkit) or ``float64``.
    ``metrics``: ``default``, or ``bevodom2``: beside the default figures, per sequence a
    ``bevodom2`` block with the figures of BEV-ODOM2's released ``evaluate_trajectory`` (see
    ``bevodom2``), averaged in ``mean``; ``bevodom2_arithmetic``: ``float64`` or ``released``
    (its float32 inverse of each predicted relative pose, for ``t_err_avg`` and ``R_err_avg``).
    ``scale_first_ate_m``: the ground-truth path the ATE** figures scale the prediction on.
    """

    preset: str = "auto"
    lengths_m: tuple[float, ...] | None = None
    step: int = 10
    align: str = "se3"  # se3 | sim3 | se2 | none
    scale_first_m: float | None = None  # monocular: scale the prediction on the first N m first
    max_dt_ms: float = 10.0
    dr_horizon_s: float = 10.0
    dr_horizons_s: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
    dr_starts: int = 500
    drift_window_m: float = 10.0
    rpe_delta: float = 1.0
    rpe_unit: str = "m"  # m | frames
    rpe_pairs: str = "estimate"  # estimate (evo's default) | reference
    frame: str = "auto"  # auto | ego | camera | gt
    score_frame: str = "ego"  # ego | gt
    min_coverage: float = 0.95
    gt_span_fails: bool = False
    kitti_arithmetic: str = "devkit"  # devkit | float64
    metrics: str = "default"  # default | bevodom2
    bevodom2_arithmetic: str = "float64"  # float64 | released
    scale_first_ate_m: float = 10.0  # ATE**: scaled on the first 10 m of ground truth, then SE(3)

    def __post_init__(self) -> None:
        from .bevodom2 import BEVODOM2_ARITHMETICS
        from .frames import FRAMES, SCORE_FRAMES
        from .metrics import ARITHMETICS, RPE_PAIRINGS

        for name, allowed in (
            ("preset", _preset_choices()),
            ("align", ALIGNS),
            ("rpe_unit", RPE_UNITS),
            ("rpe_pairs", RPE_PAIRINGS),
            ("frame", FRAMES),
            ("score_frame", SCORE_FRAMES),
            ("kitti_arithmetic", ARITHMETICS),
            ("metrics", METRIC_SETS),
            ("bevodom2_arithmetic", BEVODOM2_ARITHMETICS),
        ):
            value = getattr(self, name)
            if value not in allowed:
                _bad(f"{name} {value!r} is unknown", f"use one of {allowed}")
        self._check_numbers()

    def _check_numbers(self) -> None:
        if self.lengths_m is not None and (
            not self.lengths_m or any(not (x > 0) for x in self.lengths_m)
        ):
            _bad(
                f"lengths_m {self.lengths_m} must be positive numbers",
                "e.g. lengths_m=(10, 20, 40)",
            )
        if self.step < 1:
            _bad(
                f"step {self.step} must be >= 1", "the devkit uses 10 (one start a second at 10 Hz)"
            )
        if self.scale_first_m is not None and not self.scale_first_m > 0:
            _bad(f"scale_first_m {self.scale_first_m} must be > 0", "e.g. 10 (metres)")
        if not self.scale_first_ate_m > 0:
            _bad(f"scale_first_ate_m {self.scale_first_ate_m} must be > 0", "e.g. 10 (metres)")
        if not self.max_dt_ms >= 0:
            _bad(f"max_dt_ms {self.max_dt_ms} must be >= 0", "e.g. 10")
        if not self.rpe_delta > 0 or (
            self.rpe_unit == "frames" and self.rpe_delta != int(self.rpe_delta)
        ):
            _bad(
                f"rpe_delta {self.rpe_delta} must be > 0 (whole frames for unit 'frames')",
                "e.g. 1 (m) or 10 (frames)",
            )
        if not 0 <= self.min_coverage <= 1:
            _bad(f"min_coverage {self.min_coverage} must be within 0..1", "e.g. 0.95")
        if self.dr_starts < 1 or any(not h > 0 for h in (self.dr_horizon_s, *self.dr_horizons_s)):
            _bad("dead-reckoning horizons must be > 0 s and dr_starts >= 1", "e.g. dr_horizon_s=10")
        if not self.drift_window_m > 0:
            _bad(f"drift_window_m {self.drift_window_m} must be > 0", "e.g. 10")

    @property
    def lengths(self) -> tuple[float, ...]:
        """The segment lengths of a fixed preset (``auto`` resolves per evaluation: ``lengths_for``)."""
        return self.lengths_for(float("inf"))[0]

    def lengths_for(self, shortest_path_m: float) -> tuple[tuple[float, ...], str, str]:
        """``(lengths, preset used, why)`` for ground truths whose shortest path is given."""
        from .presets import PRESETS

        if self.lengths_m:
            return tuple(float(x) for x in self.lengths_m), "custom", "lengths_m given"
        if self.preset != "auto":
            return PRESETS[self.preset].lengths_m, self.preset, "asked for"
        name = self.resolved_preset(shortest_path_m)
        if name == "kitti":
            return (
                PRESETS[name].lengths_m,
                name,
                f"auto: shortest ground truth {shortest_path_m:.0f} m > 100 m",
            )
        return (
            PRESETS[name].lengths_m,
            name,
            f"auto: shortest ground truth {shortest_path_m:.0f} m <= 100 m (indoor)",
        )

    def resolved_preset(self, shortest_path_m: float) -> str:
        """The preset ``auto`` stands for, given the shortest ground truth."""
        from .metrics import KITTI_LENGTHS_M

        if self.preset != "auto":
            return self.preset
        return "kitti" if shortest_path_m > KITTI_LENGTHS_M[0] else "short"
