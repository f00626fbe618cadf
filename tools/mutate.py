"""A small mutation run: plant one plausible bug at a time, run the tests that should notice,
and report the mutants that survive. Every mutant must be killed (fail at least one test).

    python tools/mutate.py                    # all mutants
    python tools/mutate.py -k dyaw            # those whose name contains "dyaw"
    python tools/mutate.py --jobs 2           # two at a time
    python tools/mutate.py --rev HEAD         # into the last commit's files, not the working tree
    python tools/mutate.py --json bugs.json   # another set: [{"name", "file", "old", "new"}, ...]
                                              # run against the whole suite (or each one's "tests")

A mutant is killed only when a test fails on a value (an assertion, pytest's ``Failed``, a zjhvo
error): a fixture's error, another exception or a timeout kills nothing and is reported as such
(tools/mutant_verdict.py tells them apart); the run stops at the first kill.

Mutants are exact text replacements, each planted in its own scratch copy of the checkout (the
files git tracks or would track), which the tests import through PYTHONPATH: the working tree is
never changed, so a run can go on beside other work, several mutants at once.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    name: str
    file: str
    old: str
    new: str
    tests: str  # pytest arguments


E = "tests/test_exact.py tests/test_eval.py tests/test_eval_reference.py"
EJ = f"{E} tests/test_eval_journeys.py"
CONV = "tests/test_exact.py tests/test_convert.py tests/test_bad_input.py"
PUB = "tests/test_published.py"
VIEW = "tests/test_view.py"
SNAP = "tests/test_conversion_snapshot.py"
MUTANTS = [
    # the list of issue 10
    Mutant(
        "dyaw sign",
        "zjhvo/pairs/build.py",
        '"dyaw": dyaw,',
        '"dyaw": -dyaw,',
        "tests/test_exact.py tests/test_pairs.py tests/test_datasets.py",
    ),
    Mutant(
        "pose gap doubled",
        "zjhvo/poses.py",
        "frame_t_ns, round(max_gap_s * 1e9))",
        "frame_t_ns, round(2 * max_gap_s * 1e9))",
        CONV,
    ),
    Mutant(
        "epoch ignored in keys",
        "zjhvo/datasets/pairs.py",
        "            self._warn_epoch_mismatch(int(epoch))\n        e = self.epoch if epoch is None else epoch\n",
        "            self._warn_epoch_mismatch(int(epoch))\n        e = self.epoch\n",
        "tests/test_exact.py tests/test_datasets.py",
    ),
    Mutant(
        "sync takes the first group",
        "zjhvo/conversion/sync.py",
        "if best is None or abs(a - s) < abs(best - s):",
        "if best is None:",
        f"tests/test_cli_and_layout.py {CONV}",
    ),
    Mutant(
        "mcap stops at first corrupt chunk",
        "zjhvo/read/mcap_reader.py",
        '"error": f"{type(err).__name__}: {err}"})\n                    continue',
        '"error": f"{type(err).__name__}: {err}"})\n                    break',
        f"{CONV} tests/test_untrusted_input.py",
    ),
    Mutant(
        "bytes_lost off by a header",
        "zjhvo/read/mcap_reader.py",
        '            "bytes_lost": size - pos,\n            "start_ns": start_ns',
        '            "bytes_lost": size - pos - 9,\n            "start_ns": start_ns',
        f"{CONV} tests/test_untrusted_input.py",
    ),
    Mutant(
        "footprint 40 px wide",
        "zjhvo/flow/render.py",
        "(uu < width - 0.5)",
        "(uu < width + 40 - 0.5)",
        "tests/test_exact.py tests/test_flow.py tests/test_datasets.py",
    ),
    Mutant(
        "build-pairs CLI swaps window and distance",
        "zjhvo/cli/pairs.py",
        "PairOptions(stride, window_s, max_dist_m, (lo, hi))",
        "PairOptions(stride, max_dist_m, window_s, (lo, hi))",
        "tests/test_exact.py tests/test_cli_misuse.py tests/test_pairs.py tests/test_cli_and_layout.py",
    ),
    Mutant(
        "lateral error not re-anchored",
        "zjhvo/evaluation/metrics.py",
        "T_end = ref.T[starts] @ se3_inverse(est.T[starts]) @ est.T[e]",
        "T_end = est.T[e]",
        E,
    ),
    Mutant(
        "scale-first inverted",
        "zjhvo/evaluation/metrics.py",
        "return float(dr[k] / de[k]) if de[k] > 0 else 1.0",
        "return float(de[k] / dr[k]) if dr[k] > 0 else 1.0",
        E,
    ),
    Mutant(
        "association not de-duplicated",
        "zjhvo/evaluation/trajectory.py",
        "idx = np.nonzero(ok)[0][first]",
        "idx = np.nonzero(ok)[0]",
        E,
    ),
    Mutant(
        "live drafts treated as stale",
        "zjhvo/layout/draft.py",
        "        alive = pid != os.getpid()\n",
        "        alive = False\n",
        f"{CONV} tests/test_untrusted_input.py",
    ),
    Mutant(
        "reversal flips images",
        "zjhvo/datasets/pairs.py",
        "            cams.images(seq, j, ims[k, 1])\n",
        "            cams.images(seq, j, ims[k, 1])\n            if picks[k][4]:\n"
        "                ims[k] = ims[k][..., ::-1].copy()\n",
        "tests/test_datasets.py",
    ),
    # the code of issues 9 and 10
    Mutant(
        "epoch not in shared memory",
        "zjhvo/pairs/sampler.py",
        "torch.zeros(2, dtype=torch.int64).share_memory_()",
        "torch.zeros(2, dtype=torch.int64)",
        "tests/test_datasets.py",
    ),
    Mutant(
        "transpose instead of the devkit's inverse",
        "zjhvo/evaluation/metrics.py",
        "    inv = np.linalg.inv\n",
        "    inv = se3_inverse\n",
        E,
    ),
    Mutant(
        "no SO(3) projection when read",
        "zjhvo/evaluation/trajectory.py",
        "P[a : a + _CHUNK, :3, :3] = project_so3(T[a : a + _CHUNK, :3, :3])",
        "pass",
        E,
    ),
    Mutant(
        "float64 mean for the devkit",
        "zjhvo/evaluation/metrics.py",
        "total = np.cumsum(x.astype(np.float32), dtype=np.float32)[-1]",
        "total = np.float32(np.sum(x.astype(np.float64)))",
        E,
    ),
    Mutant(
        "rows merge by stem",
        "zjhvo/evaluation/run.py",
        "            if len(set(names)) == len(names):\n                return names",
        "            return names",
        EJ,
    ),
    Mutant("NaN in JSON", "zjhvo/evaluation/run.py", "    report = strict_json(report)\n", "", E),
    Mutant(
        "camera frame never detected",
        "zjhvo/evaluation/frames.py",
        '        for name, fwd, vert in (("ego", "+x", "z"), ("camera", "+z", "y")):',
        '        for name, fwd, vert in (("ego", "+x", "z"),):',
        EJ,
    ),
    # issue 20: every documented prediction format scores what it is
    Mutant(
        "camera-frame files not mapped through T_ego_gt",
        "zjhvo/evaluation/frames.py",
        '        return conj(est, E), Placement("camera", f"{how}; as {dataset_gt}", "T_ego_gt")',
        '        return est, Placement("camera", f"{how}; as {dataset_gt}", "T_ego_gt")',
        EJ,
    ),
    Mutant(
        "z-down ground-truth body never recognised",
        "zjhvo/evaluation/frames.py",
        "            if r < 0:\n",
        "            if r < -2:\n",
        EJ,
    ),
    Mutant(
        "coverage never fails",
        "zjhvo/evaluation/run.py",
        "    if mt.coverage < opt.min_coverage:\n",
        "    if mt.coverage < 0:\n",
        f"{EJ} tests/test_unplanted_eval.py",  # EJ's kill was no assertion (issue 33's verdict)
    ),
    Mutant(
        "coverage over every frame, not at the stride",
        "zjhvo/evaluation/matching.py",
        "    expected = int(np.floor((len(ref_all) - 1) / stride + 1e-9)) + 1\n",
        "    expected = len(ref_all)\n",
        EJ,
    ),
    Mutant(
        "KITTI files without stamps paired with the posed frames only",
        "zjhvo/evaluation/matching.py",
        "        if n == gt.frames:\n",
        "        if n == -1:\n",
        "tests/test_eval_journeys.py tests/test_sources.py",
    ),
    Mutant(
        "RPE pairs on the reference's path by default",
        "zjhvo/evaluation/metrics.py",
        '    a, b = rpe_pairs(est if pairs_from == "estimate" else ref, delta, unit)',
        "    a, b = rpe_pairs(ref, delta, unit)",
        E,
    ),
    Mutant(
        "scored in the ego frame whatever the option",
        "zjhvo/evaluation/run.py",
        '    if gt.is_sequence and gt.T_ego_gt is not None and opt.score_frame == "gt":',
        "    if False:",
        EJ,
    ),
    Mutant(
        "raw 7-digit rotations against a converted sequence",
        "zjhvo/evaluation/metrics.py",
        "    P = est.T_as_read if ref.T_raw is not None else est.T\n",
        "    P = est.T_as_read\n",
        EJ,
    ),
    Mutant(
        "--align does not reach the reported ATE",
        "zjhvo/evaluation/run.py",
        '    m["ate_m"] = _rms(e_asked)',
        '    m["ate_m"] = _rms(e3)',
        EJ,
    ),
    Mutant(
        "table Average over each row's own sequences",
        "zjhvo/evaluation/tables.py",
        "figures = [rep.sequences[s].figures[k] for s in self.common]",
        "figures = [m.figures[k] for m in rep.sequences.values()]",
        "tests/test_eval_journeys.py tests/test_paper_tables.py",
    ),
    Mutant(
        "table columns from the first report only",
        "zjhvo/evaluation/tables.py",
        "                seqs.setdefault(s)\n",
        "                if method == rows[0][0]:\n                    seqs.setdefault(s)\n",
        "tests/test_eval_journeys.py tests/test_paper_tables.py",
    ),
    Mutant(
        "a failed sequence counted in the mean",
        "zjhvo/evaluation/run.py",
        "    passed = [r for r in results if r.failed is None]\n",
        "    passed = results\n",
        EJ,
    ),
    Mutant(
        "repeated stamps keep the last",
        "zjhvo/evaluation/trajectory.py",
        "dup = np.concatenate([[False], ts[1:] == ts[:-1]])",
        "dup = np.concatenate([ts[1:] == ts[:-1], [False]])",
        E,
    ),
    Mutant(
        "checksums trusted after a kill",
        "zjhvo/layout/checksums.py",
        "    return all((seq_dir / n).is_file() and sums.get(n) == sha256_file(seq_dir / n) for n in names)",
        "    return True",
        "tests/test_crash_safety.py tests/test_pairs.py",
    ),
    Mutant(
        "temporary files 0600",
        "zjhvo/layout/files.py",
        "return os.open(tmp, flags, 0o666), tmp",
        "return os.open(tmp, flags, 0o600), tmp",
        "tests/test_crash_safety.py",
    ),
    Mutant(
        "temporary files through links",
        "zjhvo/layout/files.py",
        '        | os.O_EXCL\n        | getattr(os, "O_NOFOLLOW", 0)\n',
        "",
        "tests/test_crash_safety.py",
    ),
    Mutant(
        "top-view IPM unmirrored",
        "zjhvo/flow/ipm.py",
        "[s * r, 0.0, s * (reg.u0 - grid.o_x) * r],",
        "[r, 0.0, (reg.u0 - grid.o_x) * r],",
        "tests/test_flow.py",
    ),
    Mutant(
        "top-view flow unmirrored",
        "zjhvo/flow/render.py",
        "cu = (ox + s * R10 * oy - R11 * ox + s * ty / r, R11 - 1, -s * R10)",
        "cu = (ox + R10 * oy - R11 * ox + ty / r, R11 - 1, -R10)",
        "tests/test_flow.py",
    ),
    Mutant(
        "declared chunk size trusted",
        "zjhvo/read/bounded.py",
        "    if declared is not None and declared > limit:\n        raise DecompressionLimitError(limit, declared)\n",
        "",
        "tests/test_untrusted_input.py",
    ),
    Mutant(
        "manifest names unchecked",
        "zjhvo/layout/manifest.py",
        '    for name in doc["sequences"]:\n        check_sequence_name(root, name, path)\n',
        "",
        "tests/test_untrusted_input.py",
    ),
    Mutant(
        "external links followed",
        "zjhvo/layout/images.py",
        "        if not isinstance(link, h5py.HardLink):",
        "        if False:",
        "tests/test_untrusted_input.py",
    ),
    Mutant(
        "reserved names allowed",
        "zjhvo/layout/names.py",
        '        s = f"{s}_seq"\n',
        "        pass\n",
        "tests/test_untrusted_input.py",
    ),
    Mutant(
        "other hosts' drafts removed",
        "zjhvo/layout/draft.py",
        "if len(parts) != 4 or parts[1] != host_id() or path.is_symlink():",
        "if len(parts) != 4 or path.is_symlink():",
        "tests/test_untrusted_input.py",
    ),
    Mutant(
        "skip by size and mtime only",
        "zjhvo/conversion/convert.py",
        "    if same_files and not src.sha256:",
        "    if same_files:",
        "tests/test_untrusted_input.py tests/test_convert.py",
    ),
    Mutant(
        "any codec decoded",
        "zjhvo/layout/root.py",
        "        if not has_codec(buf, codec):",
        "        if False:",
        "tests/test_untrusted_input.py",
    ),
    Mutant(
        "override values unchecked",
        "zjhvo/profiles.py",
        '            raise ProfileError(f"{shown}: expected a finite number, got {value!r}")',
        "            pass",
        "tests/test_cli_misuse.py",
    ),
    Mutant(
        "first missing camera only",
        "zjhvo/sources/recording.py",
        "        missing = [(t, c.name) for t, c in self.cameras.by_topic.items() if t not in topics]",
        "        missing = [(t, c.name) for t, c in self.cameras.by_topic.items() if t not in topics][:1]",
        "tests/test_cli_misuse.py tests/test_bad_input.py",
    ),
    # issue 11: sources
    Mutant(
        "bayer pattern swapped",
        "zjhvo/read/pixels.py",
        '"bayer_rggb8": cv2.COLOR_BayerBG2BGR,',
        '"bayer_rggb8": cv2.COLOR_BayerRG2BGR,',
        "tests/test_sources.py -k raw_images",
    ),
    Mutant(
        "rgb8 taken as bgr8",
        "zjhvo/read/pixels.py",
        "        return np.ascontiguousarray(px[..., ::-1])",
        "        return np.ascontiguousarray(px)",
        "tests/test_sources.py -k raw_images",
    ),
    Mutant(
        "tf hop walked against its direction not inverted",
        "zjhvo/poses.py",
        "            mats.append(se3_inverse(T) if inv else T)",
        "            mats.append(T)",
        "tests/test_sources.py -k tf tests/test_convert.py",
    ),
    Mutant(
        "the recording's definitions ignored",
        "zjhvo/read/types.py",
        "            self._own.register(types)",
        '            raise ValueError("ignored")',
        "tests/test_sources.py -k other_rigs",
    ),
    Mutant(
        "planar yaw dropped",
        "zjhvo/read/decode.py",
        "    return PoseSample(t, xyz, (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))",
        "    return PoseSample(t, xyz, (0.0, 0.0, 0.0, 1.0))",
        "tests/test_sources.py -k other_rigs",
    ),
    Mutant(
        "manifest written without the root lock",
        "zjhvo/layout/manifest.py",
        "    with root_lock(root):\n        write_manifest(",
        "    with contextlib.nullcontext():\n        write_manifest(",
        "tests/test_sources.py -k two_converts",
    ),
    Mutant(
        "split parts read in reverse",
        "zjhvo/read/__init__.py",
        "    return [f for _, f in order]",
        "    return [f for _, f in order][::-1]",
        "tests/test_sources.py -k split",
    ),
    Mutant(
        "strict ignored",
        "zjhvo/conversion/convert.py",
        "        if opt.strict and s.exception is not None:",
        "        if False:",
        "tests/test_sources.py -k strict",
    ),
    Mutant(
        "ROS1 scan loses the cut chunk's salvage",
        "zjhvo/read/ros1_scan.py",
        "                    salvaged = yield from self._salvage(f, pos, size, topics, span, budget)",
        "                    salvaged = 0",
        "tests/test_sources.py -k truncated_ros1",
    ),
    # the list of issue 12 (layout v2)
    Mutant(
        "image offsets shifted by one",
        "zjhvo/layout/images.py",
        "        a, b = c.bounds[k], c.bounds[k + 1]\n        raw = c.read_direct",
        "        a, b = c.bounds[k], c.bounds[k + 1] - 1\n        raw = c.read_direct",
        "tests/test_layout_v2.py tests/test_convert.py",
    ),
    Mutant(
        "one-chunk read from the chunk's start",
        "zjhvo/layout/images.py",
        "            return None if p < 0 else os.pread(fd, b - a, p + a % C)",
        "            return None if p < 0 else os.pread(fd, b - a, p)",
        "tests/test_layout_v2.py",
    ),
    Mutant(
        "chunk position not checked once",
        "zjhvo/layout/images.py",
        "            if got is not None and got != read_all(c.ds, self.path, slice(a, b)).tobytes():\n"
        "                c.direct = False",
        "            pass",
        "tests/test_layout_v2.py",
    ),
    Mutant(
        "image spanning chunks cut at the first",
        "zjhvo/layout/images.py",
        "        lo, hi = max(a, c * chunk), min(b, (c + 1) * chunk)",
        "        lo, hi = max(a, c * chunk), min(b, (c + 1) * chunk)\n        if c > a // chunk:\n            break",
        "tests/test_layout_v2.py",
    ),
    Mutant(
        "a filter pipeline read (not refused)",
        "zjhvo/layout/images.py",
        "    if n_filters:\n",
        "    if False:\n",
        "tests/test_layout_v2.py tests/test_untrusted_h5.py",
    ),
    Mutant(
        "kind dictionary inverted",
        "zjhvo/layout/pairs_table.py",
        '            parts.append(names[idx] == "high")',
        '            parts.append(names[idx] != "high")',
        "tests/test_layout_v2.py",
    ),
    Mutant(
        "migration keeps version 1 documents",
        "zjhvo/migration.py",
        "        draft.write_info(info.with_version(SCHEMA_VERSION))",
        "        draft.write_info(info)",
        "tests/test_layout_v2.py",
    ),
    Mutant(
        "migration skips the damaged-source check",
        "zjhvo/migration.py",
        "    src = root / name\n    _check_intact(src)",
        "    src = root / name",
        "tests/test_layout_v2.py",
    ),
    Mutant(
        "migration replaces before the draft is complete",
        "zjhvo/migration.py",
        "        draft.write_info(info.with_version(SCHEMA_VERSION))\n        verify_migrated(src, draft.dir)\n        draft.publish(overwrite=True)",
        "        draft.publish(overwrite=True)\n        draft.write_info(info.with_version(SCHEMA_VERSION))",
        "tests/test_layout_v2.py tests/test_crash_safety.py -k migrate",
    ),
    Mutant(
        "manifest at version 2 before every sequence",
        "zjhvo/migration.py",
        "            p = _plan(root, name)\n",
        "            write_manifest(root, names)\n            p = _plan(root, name)\n",
        "tests/test_layout_v2.py",
    ),
    Mutant(
        "pair blocks' bound without the radii",
        "zjhvo/pairs/build.py",
        "(max_d + rad[A] + rad[C] + slack) ** 2",
        "(max_d + slack) ** 2",
        "tests/test_pairs.py",
    ),
    Mutant(
        "pairs digest of the bytes before the footer",
        "zjhvo/layout/pairs_table.py",
        "        self._writer.close()\n        self._file.close()\n        self.sha256 = self._file.sha.hexdigest()",
        "        self.sha256 = self._file.sha.hexdigest()\n        self._writer.close()\n        self._file.close()",
        "tests/test_pairs.py tests/test_crash_safety.py -k pairs",
    ),
    # the paper's datasets (issue 13)
    Mutant(
        "KITTI poses taken as the ego's (no Tr)",
        "zjhvo/sources/kitti.py",
        "T_map_ego = se3_inverse(tr) @ T @ tr",
        "T_map_ego = T",
        PUB,
    ),
    Mutant(
        "KITTI camera offset with the wrong sign",
        "zjhvo/sources/kitti.py",
        "T_ego_cam0 @ se3_inverse(T_cam_cam0)",
        "T_ego_cam0 @ T_cam_cam0",
        PUB,
    ),
    Mutant(
        "NCLT world and body left z down",
        "zjhvo/sources/nclt.py",
        "T_map_ego = FLIP_X @ W @ FLIP_X",
        "T_map_ego = W",
        PUB,
    ),
    Mutant(
        "NCLT camera rolled by BEV-ODOM2's camNormal",
        "zjhvo/sources/nclt.py",
        "T = FLIP_X @ _ssc(X_BODY_LB3) @ _ssc(x)  #",
        "T = FLIP_X @ _ssc(X_BODY_LB3) @ _ssc(x) @ _ssc([0, 0, 0, 0, 0, 90])  #",
        PUB,
    ),
    Mutant(
        "turned K off by a pixel",
        "zjhvo/sources/published.py",
        "[[fy, 0.0, height - 1 - cy]",
        "[[fy, 0.0, height - cy]",
        PUB,
    ),
    Mutant(
        "scaled K without the pixel-centre convention",
        "zjhvo/sources/nclt.py",
        "Ks[0, 2] = (K[0, 2] + 0.5) * s - 0.5",
        "Ks[0, 2] = K[0, 2] * s",
        PUB,
    ),
    Mutant(
        "Oxford mono cameras read as GBRG",
        "zjhvo/sources/oxford.py",
        'return Sensor(base, base, base, "rggb", rect)',
        'return Sensor(base, base, base, "gbrg", rect)',
        PUB,
    ),
    Mutant(
        "Oxford camera extrinsics read as the cameras' poses",
        "zjhvo/sources/oxford.py",
        "    return se3_inverse(read_extrinsics(path))\n",
        "    return read_extrinsics(path)\n",
        PUB,
    ),
    Mutant(
        "Oxford roots converted with the cameras' poses not refused",
        "zjhvo/layout/outdated.py",
        "    if problem is not None:\n        raise OutdatedSequenceError(",
        "    if False:\n        raise OutdatedSequenceError(",
        PUB,
    ),
    Mutant(
        "Oxford INS lever arm ignored",
        "zjhvo/sources/oxford.py",
        "FLIP_X @ T_ned_ins @ se3_inverse(T_vehicle_ins) @ FLIP_X",
        "FLIP_X @ T_ned_ins @ FLIP_X",
        PUB,
    ),
    Mutant(
        "Oxford LUT axes swapped",
        "zjhvo/sources/oxford.py",
        "return maps[0], maps[1]",
        "return maps[1], maps[0]",
        PUB,
    ),
    Mutant(
        "ceiling share of the wrong tier",
        "zjhvo/evaluation/run.py",
        'dr.availability[h][f"{ceiling_m:g}"]',
        'dr.availability[h]["3.66"]',
        "tests/test_paper_tables.py",
    ),
    # issue 21: commands answer before the heavy libraries load
    Mutant(
        "OpenCV loaded with the root reader",
        "zjhvo/layout/root.py",
        "import numpy as np\n",
        "import cv2  # noqa: F401\nimport numpy as np\n",
        "tests/test_startup.py",
    ),
    Mutant(
        "torch loaded with the numpy flow (so by the viewer)",
        "zjhvo/flow/render.py",
        "import numpy as np\n",
        "import numpy as np\nimport torch  # noqa: F401\n",
        "tests/test_startup.py",
    ),
    Mutant(
        "rerun loaded before the sequence is checked",
        "zjhvo/view/__init__.py",
        "    opt = options or ViewOptions()\n    t0 = time.perf_counter()\n",
        "    opt = options or ViewOptions()\n    require_rerun()\n    t0 = time.perf_counter()\n",
        "tests/test_startup.py",
    ),
    # zjhvo view (issue 14)
    Mutant(
        "view: ego poses without the origin",
        "zjhvo/view/streams.py",
        "translation=T[posed, :3, 3] - origin,",
        "translation=T[posed, :3, 3],",
        VIEW,
    ),
    Mutant(
        "view: images of the next frame",
        "zjhvo/view/streams.py",
        "blobs = [seq.encoded(cam, int(k)) for k in part]",
        "blobs = [seq.encoded(cam, min(int(k) + 1, len(seq) - 1)) for k in part]",
        VIEW,
    ),
    Mutant(
        "view: K transposed",
        "zjhvo/view/streams.py",
        "image_from_camera=c.K,",
        "image_from_camera=c.K.T,",
        VIEW,
    ),
    Mutant(
        "view: flow in the paper convention whatever was asked",
        "zjhvo/view/streams.py",
        "flow = flow_numpy(T_rel, grid, region)",
        "flow = flow_numpy(T_rel, BevGrid(grid.size, grid.resolution_m), region)",
        VIEW,
    ),
    # untrusted input, round two (issue 22)
    Mutant(
        "YAML aliases expanded",
        "zjhvo/yamlio.py",
        "        if isinstance(event, yaml.AliasEvent):",
        "        if False:",
        "tests/test_untrusted_input.py -k yaml",
    ),
    Mutant(
        "a FIFO read as a document",
        "zjhvo/inputs.py",
        "        if not stat.S_ISREG(st.st_mode):",
        "        if False:",
        "tests/test_untrusted_roots.py",
    ),
    Mutant(
        "JSON overflow to infinity accepted",
        "zjhvo/inputs.py",
        "parse_float=_finite",
        "parse_float=float",
        "tests/test_untrusted_roots.py",
    ),
    Mutant(
        "Parquet footer rows not checked",
        "zjhvo/layout/tables.py",
        "    if max_rows is not None and rows > max_rows:",
        "    if False:",
        "tests/test_untrusted_roots.py",
    ),
    Mutant(
        "unwritten image chunks read as zeros",
        "zjhvo/layout/images.py",
        "        return -(-ds.shape[0] // ds.chunks[0]) - int(ds.id.get_num_chunks())",
        "        return 0",
        "tests/test_untrusted_roots.py",
    ),
    Mutant(
        "offsets length not checked before reading",
        "zjhvo/layout/images.py",
        "        if max_images is not None and off.shape[0] > max_images + 1:",
        "        if False:",
        "tests/test_untrusted_roots.py",
    ),
    Mutant(
        "checksums may name paths",
        "zjhvo/layout/checksums.py",
        "        if not is_plain_name(name):",
        "        if False:",
        "tests/test_untrusted_roots.py",
    ),
    Mutant(
        "pose file lines unbounded",
        "zjhvo/textarrays.py",
        "    if lines and max(map(len, lines)) > max_line:",
        "    if False:",
        "tests/test_untrusted_roots.py tests/test_untrusted_text.py",
    ),
    Mutant(
        "pose numbers unbounded",
        "zjhvo/evaluation/trajectory.py",
        "    huge = np.isfinite(out) & (np.abs(out) > MAX_POSE_VALUE)",
        "    huge = np.zeros(out.shape, bool)",
        "tests/test_untrusted_roots.py",
    ),
    Mutant(
        "duration_s not checked against the span",
        "zjhvo/validation.py",
        "    if abs(span.duration_s - (span.end_ns - span.start_ns) / 1e9) > 1e-6:",
        "    if False:",
        "tests/test_validate_findings.py",
    ),
    Mutant(
        "repeated pose stamps keep the last",
        "zjhvo/poses.py",
        "            keep[1:] = t[1:] != t[:-1]",
        "            keep[:-1] = t[1:] != t[:-1]",
        "tests/test_bad_input.py",
    ),
    # issue 22, round two: recordings, trees, names, shared roots, migrate
    Mutant(
        "heal without the root lock",
        "zjhvo/layout/draft.py",
        "    with root_lock(root):\n        remove_partial_files(root, [MANIFEST])",
        "    if True:\n        remove_partial_files(root, [MANIFEST])",
        "tests/test_shared_roots.py",
    ),
    Mutant(
        "root lock not re-entrant",
        "zjhvo/layout/manifest.py",
        "    if depth.get(key):",
        "    if False:",
        "tests/test_shared_roots.py",
    ),
    Mutant(
        "camera names matched by prefix",
        "zjhvo/layout/names.py",
        "_CAMERA_NAME.fullmatch(name) is not None",
        "_CAMERA_NAME.match(name) is not None",
        "tests/test_untrusted_names.py",
    ),
    Mutant(
        "profile paths may climb out",
        "zjhvo/layout/names.py",
        'all(p not in ("", ".", "..") for p in parts)',
        'all(p not in ("", ".") for p in parts)',
        "tests/test_untrusted_names.py",
    ),
    Mutant(
        "names shown uncut",
        "zjhvo/layout/names.py",
        "    return text if len(text) <= limit else",
        "    return text if True else",
        "tests/test_untrusted_names.py",
    ),
    Mutant(
        "ROS1 chunks ignore their declared size",
        "zjhvo/read/rosbags_reader.py",
        'declared = int.from_bytes(size[:4], "little") if size else None',
        "declared = None",
        "tests/test_untrusted_recordings.py",
    ),
    Mutant(
        "whole-file zstd of anything",
        "zjhvo/read/bounded.py",
        "        if not head.startswith(_SQLITE):\n            raise StorageFileError(",
        "        if False:\n            raise StorageFileError(",
        "tests/test_untrusted_recordings.py",
    ),
    Mutant(
        "self-holding definitions used",
        "zjhvo/read/types.py",
        "                if k in on_path:",
        "                if False:",
        "tests/test_untrusted_recordings.py",
    ),
    Mutant(
        "recording names shown raw",
        "zjhvo/read/base.py",
        "    if len(name) <= max_chars and name.isprintable():",
        "    if True:",
        "tests/test_untrusted_recordings.py",
    ),
    Mutant(
        "ROS2 folder FIFOs opened",
        "zjhvo/read/__init__.py",
        "        _regular_files_only(path)\n",
        "",
        "tests/test_untrusted_recordings.py",
    ),
    Mutant(
        "FIFO sources accepted",
        "zjhvo/sources/base.py",
        "    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):",
        "    if False:",
        "tests/test_untrusted_recordings.py",
    ),
    Mutant(
        "tree lines unbounded",
        "zjhvo/read/release.py",
        "            if len(line) > max_line:",
        "            if len(line) > 100 * max_line:",
        "tests/test_untrusted_trees.py",
    ),
    Mutant(
        "tree numbers may be NaN",
        "zjhvo/read/release.py",
        "        if not math.isfinite(v):",
        "        if False:",
        "tests/test_untrusted_trees.py",
    ),
    Mutant(
        "pixel ceiling 64x",
        "zjhvo/read/release.py",
        "        if size[0] * size[1] > MAX_IMAGE_PIXELS:",
        "        if size[0] * size[1] > 64 * MAX_IMAGE_PIXELS:",
        "tests/test_untrusted_trees.py",
    ),
    Mutant(
        "tree links may lead out",
        "zjhvo/read/release.py",
        "        p.resolve(strict=True).relative_to(tree.resolve())\n        return True",
        "        p.resolve(strict=True)\n        return True",
        "tests/test_untrusted_trees.py",
    ),
    Mutant(
        "oversized images kept",
        "zjhvo/conversion/convert.py",
        "            elif len(im.data) > max_image_bytes(*size):",
        "            elif len(im.data) > 100 * max_image_bytes(*size):",
        "tests/test_bad_input.py",
    ),
    Mutant(
        "migrate what does not validate",
        "zjhvo/migration.py",
        "    found = validate_sequence(seq, root_version=1)\n    if found:",
        "    found = validate_sequence(seq, root_version=1)\n    if False:",
        "tests/test_untrusted_migrate.py",
    ),
    Mutant(
        "pairs rows unbounded",
        "zjhvo/validation.py",
        "        if n is not None and rows > n * (n - 1):",
        "        if False:",
        "tests/test_untrusted_migrate.py tests/test_validate_findings.py",
    ),
    Mutant(
        "source hashing blocks on FIFOs",
        "zjhvo/layout/checksums.py",
        "    with open_regular(path, sys.maxsize) as f:",
        '    with path.open("rb") as f:',
        "tests/test_untrusted_input.py -k hashing_refuses",
    ),
    Mutant(
        "inspect misses a FIFO pose file",
        "zjhvo/inspection/tree.py",
        "        if os.path.lexists(d / name):",
        "        if (d / name).is_file():",
        "tests/test_untrusted_trees.py",
    ),
    Mutant(
        "inspect prints raw names",
        "zjhvo/inspection/report.py",
        '    return "\\n".join(escape(ln, max_chars=MAX_LINE) for ln in lines)',
        '    return "\\n".join(lines)',
        "tests/test_untrusted_names.py tests/test_untrusted_recordings.py",
    ),
    # issue 23: the newcomer list
    Mutant(
        "one int size is not square",
        "zjhvo/datasets/common.py",
        "    hw = (size, size) if isinstance(size, int) else tuple(size)",
        "    hw = (size, 2 * size) if isinstance(size, int) else tuple(size)",
        "tests/test_api_traps.py",
    ),
    Mutant(
        "unmet p_high silent",
        "zjhvo/datasets/pairs.py",
        "        if self.p_high > 0 and share < self.p_high - 0.05:",
        "        if False:",
        "tests/test_api_traps.py",
    ),
    Mutant(
        "negative frames not from the end",
        "zjhvo/layout/root.py",
        "        return r.read(cam, frame + len(self) if -len(self) <= frame < 0 else frame)",
        "        return r.read(cam, frame)",
        "tests/test_api_traps.py",
    ),
    Mutant(
        "window end exclusive of its last frame",
        "zjhvo/conversion/convert.py",
        "            self.opt.end_s is None or t_s <= self.opt.end_s",
        "            self.opt.end_s is None or t_s < self.opt.end_s - 0.5",
        "tests/test_cli_conventions.py",
    ),
    Mutant(
        "excluded topics still read",
        "zjhvo/sources/recording.py",
        "        return want - self.options.exclude_topics",
        "        return want",
        "tests/test_cli_conventions.py",
    ),
    Mutant(
        "a path is its characters",
        "zjhvo/conversion/paths.py",
        "        return [Path(paths)]",
        "        return [Path(c) for c in str(paths)]",
        "tests/test_cli_conventions.py",
    ),
    Mutant(
        "a sequence given itself keeps a narrow tree",
        "zjhvo/sources/published.py",
        "        if self.given_itself and near:",
        "        if False:",
        "tests/test_cli_conventions.py",
    ),
    Mutant(
        "progress counts every topic",
        "zjhvo/sources/recording.py",
        "        return self.reader.message_count(set(self.cameras.by_topic))",
        "        return self.reader.message_count(self._wanted())",
        "tests/test_cli_conventions.py",
    ),
    # issue 23: pictures
    Mutant(
        "wrong poses pass the preview",
        "zjhvo/flow/verdict.py",
        "    if nudge is not None and nudge.ratio >= NUDGE_RATIO:",
        "    if nudge is not None and nudge.ratio >= 10 * NUDGE_RATIO:",
        "tests/test_pictures.py",
    ),
    Mutant(
        "unresolved cells scored",
        "zjhvo/flow/ipm.py",
        "    resolved = pixels_per_cell(cam, grid, region) >= MIN_PIXELS_PER_CELL",
        "    resolved = pixels_per_cell(cam, grid, region) >= 0.0",
        "tests/test_pictures.py",
    ),
    Mutant(
        "stale previews kept",
        "zjhvo/flow/export.py",
        "        if m and int(m.group(1)) >= keep and (p.is_file() or p.is_symlink()):",
        "        if False:",
        "tests/test_pictures.py",
    ),
    # issue 25: Ray
    Mutant(
        "a failure on the cluster names no node",
        "zjhvo/conversion/cluster.py",
        '                    s = replace(s, error=f"on node {node}: {s.error}")',
        "                    pass",
        "tests/test_ray.py",
    ),
    Mutant(
        "a part mapped one pair late",
        "zjhvo/flow/export.py",
        "            lay[a:b] = h5py.VirtualSource(",
        "            lay[a + (a > 0) : b + (a > 0)] = h5py.VirtualSource(",
        "tests/test_ray.py",
    ),
    Mutant(
        "a symlinked part of a flow export read through",
        "zjhvo/flow/export.py",
        "                if stat.S_ISLNK(st.st_mode):",
        "                if False:",
        "tests/test_untrusted_flow_exports.py",
    ),
    Mutant(
        "read_pairs never swaps a reversed pair",
        "zjhvo/ray.py",
        '            "i": np.where(rev, j, i),',
        '            "i": np.where(rev, i, i),',
        "tests/test_ray.py",
    ),
    Mutant(
        "previews of the first pairs only",
        "zjhvo/flow/export.py",
        '    order = np.argsort(-yaw_abs, kind="stable")',
        "    order = np.arange(yaw_abs.size)",
        "tests/test_pictures.py",
    ),
    # issue 30: the snapshot compares computed floats within tolerances; it still sees each of
    # these (tests/test_conversion_snapshot.py alone)
    Mutant(
        "snapshot: a pose off by 1e-6 m",
        "zjhvo/conversion/convert.py",
        '        "t_ns": t_frames,\n        **cols,\n',
        '        "t_ns": t_frames,\n        **cols,\n        "x": cols["x"] + 1e-6,\n',
        SNAP,
    ),
    Mutant(
        "snapshot: a published tree's last frame dropped",
        "zjhvo/sources/published.py",
        "        for im in heapq.merge(*self.lists.values(), key=lambda r: r.stamp_ns):",
        "        for im in heapq.merge(*(v[:-1] for v in self.lists.values()), key=lambda r: r.stamp_ns):",
        SNAP,
    ),
    Mutant(
        "snapshot: sequence.json's keys in another order",
        "zjhvo/layout/documents.py",
        '            "topics": self.topics.to_dict(),\n            "stamp": self.stamp,\n',
        '            "stamp": self.stamp,\n            "topics": self.topics.to_dict(),\n',
        SNAP,
    ),
    Mutant(
        "snapshot: one image byte changed",
        "zjhvo/layout/images.py",
        '            data = np.frombuffer(b"".join(parts), np.uint8)\n',
        '            data = np.frombuffer(b"".join(parts), np.uint8).copy()\n'
        "            data[data.size // 2 : data.size // 2 + 1] ^= 1\n",
        SNAP,
    ),
    # issue 31: published files as they are
    Mutant(
        "nclt: rows with a utime and no solution refused again",
        "zjhvo/sources/nclt.py",
        "    no_solution = np.isnan(rows[:, 1:]).all(axis=1) & (t_ok | np.isnan(t))\n",
        "    no_solution = np.isnan(rows).all(axis=1)\n",
        PUB,
    ),
    Mutant(
        "two files: coverage counted at the ground truth's rate",
        "zjhvo/evaluation/matching.py",
        "        min(1.0, a.size / max(len(est), 1)),\n",
        "        min(1.0, a.size / gt_expected),\n",
        "tests/test_eval_files.py",
    ),
    Mutant(
        "two files: the frame asked for when it changes no number",
        "zjhvo/evaluation/frames.py",
        '    if conv is None and est.kind != "relative":\n',
        '    if conv is None and est.kind == "no such kind":\n',
        "tests/test_eval_files.py",
    ),
    Mutant(
        "oxford: rows not INS_SOLUTION_GOOD dropped unsaid",
        "zjhvo/sources/oxford.py",
        "        if len(f) == width:\n",
        "        if len(f) == width and (status_at is None or f[status_at].strip() == GOOD_STATUS.encode()):\n",
        PUB,
    ),
]


def scratch_copy(dest: Path, rev: str | None = None) -> None:
    """The checkout's files (tracked, and untracked but not ignored) copied into ``dest``; with
    ``rev``, the files of that commit instead (a run that edits go on beside cannot disturb)."""
    if rev is not None:
        archive = subprocess.run(["git", "archive", rev], cwd=ROOT, capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
        return
    files = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.split(b"\0")
    for f in filter(None, files):
        src = ROOT / os.fsdecode(f)
        if src.is_file():
            (dest / os.fsdecode(f)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / os.fsdecode(f))


def verdicts(path: Path) -> list[dict[str, str]]:
    """The failed phases tools/mutant_verdict.py recorded, in order."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def run(m: Mutant, timeout: int, rev: str | None = None) -> tuple[str, float, str]:
    """Plant ``m`` and run its tests: ``killed`` only when a test failed on a value (an
    assertion, pytest's ``Failed``, a zjhvo error; see tools/mutant_verdict.py); ``ERRORS ONLY``
    when tests broke without catching anything (a fixture's error, a ``TypeError``); ``TIMEOUT``
    when the run outlived ``timeout`` (a hang is not a caught value either)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="zjhvo-mutant-") as tmp:
        work = Path(tmp)
        scratch_copy(work, rev)
        text = (work / m.file).read_text()
        if text.count(m.old) != 1:
            return "NOT FOUND", 0.0, f"{m.old[:60]!r} occurs {text.count(m.old)} times in {m.file}"
        (work / m.file).write_text(text.replace(m.old, m.new))
        shutil.copy2(Path(__file__).with_name("mutant_verdict.py"), work / "tools")
        log = work / "verdicts.jsonl"
        env = {**os.environ, "PYTHONPATH": str(work), "ZJHVO_MUTANT_VERDICTS": str(log)}
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"]
        cmd += ["-p", "tools.mutant_verdict"]
        try:
            r = subprocess.run(
                [*cmd, *m.tests.split()],
                cwd=work,
                env=env,
                capture_output=True,
                text=True,
                timeout=timeout,
            )
        except subprocess.TimeoutExpired:
            return "TIMEOUT", time.perf_counter() - t0, f"(over {timeout} s)"
        seen = verdicts(log)
        kills = [v for v in seen if v["verdict"] == "kill"]
        if kills:
            status, last = "killed", f"{kills[0]['test']}: {kills[0]['message'][:120]}"
        elif seen:
            status = "ERRORS ONLY"
            last = f"{len(seen)} broke, none on a value; first {seen[0]['test']} ({seen[0]['phase']}): "
            last += seen[0]["message"][:100]
        elif r.returncode == 5:
            status, last = "NO TESTS", ""
        elif r.returncode != 0:  # pytest itself failed (collection, a usage error)
            status = "ERRORS ONLY"
            last = (r.stdout.strip().splitlines() or r.stderr.strip().splitlines() or [""])[-1]
        else:
            status, last = "SURVIVED", (r.stdout.strip().splitlines() or [""])[-1]
    return status, time.perf_counter() - t0, last


def load_json(path: Path) -> list[Mutant]:
    """A set written elsewhere (e.g. by someone who has not seen the tests): the whole suite
    unless an entry names its ``tests``."""
    doc = json.loads(path.read_text())
    return [Mutant(d["name"], d["file"], d["old"], d["new"], _tests_of(d)) for d in doc]


def _tests_of(d: dict) -> str:
    """A JSON mutant's ``tests``: pytest's arguments as one string or as a list (default: the
    whole suite on two workers)."""
    t = d.get("tests", "tests -n 2")
    return " ".join(t) if isinstance(t, list) else str(t)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-k", default="", help="only mutants whose name contains this")
    ap.add_argument("--timeout", type=int, default=600)
    ap.add_argument("--jobs", type=int, default=1, help="mutants run at once")
    ap.add_argument("--json", type=Path, help="a set of mutants from a JSON file instead")
    ap.add_argument("--rev", help="plant into the files of this commit (default: the working tree)")
    a = ap.parse_args()
    chosen = [
        m for m in (load_json(a.json) if a.json else MUTANTS) if a.k.lower() in m.name.lower()
    ]
    survivors = []
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=a.jobs) as ex:
        for m, (status, secs, last) in zip(
            chosen, ex.map(lambda m: run(m, a.timeout, a.rev), chosen), strict=True
        ):
            print(f"{status:9s} {secs:6.1f} s  {m.name}  [{last}]", flush=True)
            if status != "killed":
                survivors.append(m.name)
    print(
        f"{len(chosen) - len(survivors)} of {len(chosen)} mutants killed in "
        f"{time.perf_counter() - t0:.0f} s; survivors: {survivors or 'none'}"
    )
    return 1 if survivors else 0


if __name__ == "__main__":
    raise SystemExit(main())
