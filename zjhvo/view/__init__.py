"""``zjhvo view``: a converted sequence, its pairs, its flow and a prediction in the Rerun viewer.

Needs the optional extra: ``pip install "zjhvo[view]"`` (``rerun-sdk``); the rest of zjhvo
never imports it. ``view(root, sequence, ViewOptions(save="run.rrd"))`` writes a recording for
headless machines (open it with ``rerun run.rrd``), ``serve=True`` starts the web viewer, and
otherwise the native viewer is spawned. Images go through as stored (JPEG or PNG bytes, never
decoded here); see ``streams`` for the entities.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import OutputError, PairsError, ZjhvoError
from .options import ViewOptions

if TYPE_CHECKING:  # numpy loads when a view is sent: the CLI reads ViewOptions before that
    import numpy as np

log = logging.getLogger(__name__)

_HEADLESS = (
    "write a file with --save run.rrd (open it with `rerun run.rrd` where there is a screen), "
    "or use --serve for the web viewer"
)

WEB_PORT = 9090

#: The rerun-sdk versions this module is tested with (pyproject's ``view`` extra).
RERUN_VERSIONS = ">=0.41,<0.42"


@dataclass
class ViewSummary:
    """What was sent: the sequence, the frames, images per camera, anchors with pair lines, the
    flow pair, matched prediction poses, where it went and how long it took."""

    sequence: str
    frames: int
    images: dict[str, int] = field(default_factory=dict)
    anchors: int = 0
    flow: dict[str, Any] | None = None
    prediction_poses: int = 0
    origin: list[float] = field(default_factory=list)  # subtracted from map positions (float32)
    sink: str = "save"
    target: str | None = None
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)


def require_rerun() -> Any:
    """The ``rerun`` module, or a ``ZjhvoError`` that says how to install it."""
    try:
        import rerun as rr
    except ImportError:
        raise ZjhvoError(
            "zjhvo view needs the Rerun SDK, which is not installed",
            hint='pip install "zjhvo[view]"',
        ) from None
    return rr


def view(
    root: str | Path, sequence: str | None = None, options: ViewOptions | None = None
) -> ViewSummary:
    """Send ``sequence`` of ``root`` (default: its only or first sequence) to Rerun."""
    import numpy as np

    from ..layout.root import Root

    opt = options or ViewOptions()
    t0 = time.perf_counter()
    ds = Root(root)
    sequence = sequence or ds.select()[0]
    seq = ds[sequence]
    cams = tuple(opt.cameras or seq.cameras)
    for c in cams:
        seq.codec(c)  # an unknown camera is an error naming the sequence's cameras
    n = len(seq)
    stop = n if opt.stop is None else min(int(opt.stop), n)
    if opt.start >= n:
        raise ZjhvoError(
            f"--start {opt.start} is past the last frame ({n - 1})", path=seq.dir, hint="lower it"
        )
    frames = np.arange(int(opt.start), stop, int(opt.every), dtype=np.int64)
    rr = require_rerun()  # after the arguments were checked: a typo answers at once
    summary = ViewSummary(sequence, int(frames.size), sink=opt.sink)
    rec = rr.RecordingStream("zjhvo", recording_id=f"{Path(ds.root).resolve()}::{sequence}")
    tmp = _open_sink(rec, rr, opt, summary)
    try:
        try:
            _send(rec, seq, frames, cams, opt, summary)
            rec.flush()
        except RuntimeError as err:  # the viewer went away or never listened
            raise ZjhvoError(f"Rerun did not take the data: {err}", hint=_HEADLESS) from err
        if tmp is not None:
            rec.disconnect()
            os.replace(tmp, opt.save)  # type: ignore[arg-type]
    except BaseException:
        if tmp is not None:
            rec.disconnect()
            tmp.unlink(missing_ok=True)
        raise
    summary.seconds = time.perf_counter() - t0
    return summary


def _open_sink(rec: Any, rr: Any, opt: ViewOptions, summary: ViewSummary) -> Path | None:
    """Connect ``rec`` to its sink; for ``save``, the temporary file beside the target."""
    if opt.save is not None:
        from ..layout.files import create_temporary, ensure_parent

        out = Path(opt.save)
        ensure_parent(out)
        if out.is_dir():
            raise OutputError("is a folder", path=out, hint="give a file name ending in .rrd")
        # an exclusive temporary file beside the target (never a planted link, the umask's
        # mode), renamed at the end
        fd, tmp = create_temporary(out)
        os.close(fd)
        rec.save(tmp)
        summary.target = str(out)
        return tmp
    if opt.serve:
        uri = rec.serve_grpc()
        rr.serve_web_viewer(web_port=WEB_PORT, connect_to=uri, open_browser=False)
        summary.target = f"http://localhost:{WEB_PORT} (data at {uri})"
        return None
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise ZjhvoError(
            "there is no screen for the native Rerun viewer (neither DISPLAY nor WAYLAND_DISPLAY "
            "is set)",
            hint=_HEADLESS,
        )
    try:
        rec.spawn()
    except Exception as err:  # no viewer binary
        raise ZjhvoError(
            f"cannot start the Rerun viewer ({err})",
            hint=_HEADLESS,
        ) from err
    summary.target = "native viewer"
    return None


def _send(
    rec: Any,
    seq: Any,
    frames: np.ndarray,
    cams: tuple[str, ...],
    opt: ViewOptions,
    summary: ViewSummary,
) -> None:
    from . import streams

    origin = streams.origin_of(seq)
    summary.origin = origin.tolist()
    streams.log_static(rec, seq, cams, origin)
    summary.images = streams.log_frames(rec, seq, frames, cams, opt.batch, origin)
    index = _pair_index(seq, summary) if (opt.pairs or opt.flow is not None) else None
    if index is not None and opt.pairs:
        summary.anchors = streams.log_pairs(rec, seq, index, frames, origin)
    pair = opt.flow or (streams.first_pair(index, frames) if index is not None else None)
    if pair is not None:
        _check_pair(seq, pair)
        summary.flow = streams.log_flow(
            rec, seq, pair, opt.grid, opt.region, opt.arrow_step, origin
        )
    elif index is not None:
        summary.notes.append("no anchor with a partner in the frames shown: no flow")
    if opt.pred is not None:
        t, T, err = _aligned_prediction(seq, opt)
        summary.prediction_poses = streams.log_prediction(rec, t, T, err, origin)
    rec.send_blueprint(streams.blueprint(cams, summary.flow is not None, opt.pred is not None))


def _pair_index(seq: Any, summary: ViewSummary) -> Any:
    from ..pairs.index import load_pair_index

    try:
        return load_pair_index(seq)
    except PairsError as err:
        summary.notes.append(f"no pairs shown: {err.problem} ({err.hint or 'zjhvo build-pairs'})")
        return None


def _check_pair(seq: Any, pair: tuple[int, int]) -> None:
    n = len(seq)
    for k in pair:
        if not 0 <= k < n:
            raise ZjhvoError(f"--flow frame {k} is outside 0..{n - 1}", path=seq.dir)
        if not seq.has_pose[k]:
            raise ZjhvoError(
                f"--flow frame {k} has no pose", path=seq.dir, hint="pick frames with a pose"
            )


def _aligned_prediction(seq: Any, opt: ViewOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The prediction paired with the sequence, placed onto its frame and aligned as ``zjhvo
    eval`` does: ``(t_ns, T_aligned (M, 4, 4), position error (M,))``."""
    import numpy as np

    from ..evaluation.ground_truth import sequence_gt
    from ..evaluation.run import EvalOptions, evaluate_one
    from ..evaluation.trajectory import read_trajectory

    gt = sequence_gt(seq)
    pred = read_trajectory(opt.pred, times=opt.times)  # type: ignore[arg-type]
    res = evaluate_one(
        gt,
        pred,
        EvalOptions(align=opt.align, min_coverage=0),
        seq.dir.name,
        pred_path=str(opt.pred),
    )
    al = res.est_aligned
    err = np.linalg.norm(res.ref.T[:, :3, 3] - al.T[:, :3, 3], axis=1)
    return np.asarray(al.t_ns), al.T, err


__all__ = ["RERUN_VERSIONS", "ViewOptions", "ViewSummary", "require_rerun", "view"]
