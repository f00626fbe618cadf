"""``sequence.json``'s ``source``, ``topics`` and ``recovery`` as typed documents: every kind of
source's document reads into them and writes back as it was (values and key order), reads as
the JSON object it was (``info.source["frames"]``), and keys a later zjhvo adds survive."""

from __future__ import annotations

import json

import pytest

from zjhvo.layout.documents import Recovery, SequenceInfo, SourceInfo, Topics

SEQ = {
    "schema_version": 2,
    "name": "s",
    "writer": "zjhvo 0.1.0",
    "profile": {"name": "p", "kind": "bag"},
    "stamp": "header",
    "cameras": ["cam"],
    "counts": {"frames": 2, "frames_with_pose": 2, "poses": 3, "dropped_frames": {}},
    "time_span": {"start_ns": 0, "end_ns": 10, "duration_s": 1e-8},
    "path_length_m": 0.0,
    "warnings": [],
}
RECORDING_SOURCE = {
    "kind": "mcap",
    "path": "/data/rec.mcap",
    "sha256": "ab" * 32,
    "calibration_file": "/data/calib.yaml",
    "window": {"start_s": 0.5, "end_s": None, "start_ns": 17, "frames_outside": 3},
    "excluded_topics": ["/tf"],
    "files": [{"path": "rec.mcap", "size": 10, "mtime_ns": 5}],
    "size": 10,
}
PUBLISHED_SOURCE = {
    "kind": "kitti",
    "path": "/data/kitti/05",
    "sha256": "cd" * 32,
    "frames": {"T_ego_gt": [[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]]},
    "files": [{"path": "calib.txt", "size": 1, "mtime_ns": 2}],
    "size": 1,
}
RECORDING_TOPICS = {
    "cameras": {"cam": "/cam/image/compressed"},
    "camera_info": {"cam": "/cam/camera_info"},
    "tf_static": "/tf_static",
    "localisation": {"topic": "/loc", "type": "PoseStamped"},
    "types": {"/loc": "geometry_msgs/msg/PoseStamped"},
    "definitions": {"/loc": "recording"},
}
TREE_TOPICS = {
    "cameras": {"cam": {"folder": "image_0", "files": 20, "processing": []}},
    "localisation": {"file": "poses.txt", "type": "kitti"},
}
MCAP_RECOVERY = {
    "complete": False,
    "file_size": 100,
    "truncated": {"at_byte": 40, "bytes_lost": 60, "start_ns": 1, "end_ns": 2},
    "corrupt_records": [{"at_byte": 8, "error": "bad"}],
    "recovered_log_range_ns": [1, 2],
}
ROS1_SCAN = {
    "complete": True,
    "file_size": 100,
    "truncated": None,
    "corrupt_records": [],
    "recovered_log_range_ns": [1, 2],
    "chunks_recovered": 4,
    "method": "chunk scan",
    "reason": "index cut",
}
SPLIT = {"parts": {"a_0.db3": MCAP_RECOVERY}}


@pytest.mark.parametrize(
    "source, topics, recovery",
    [
        (RECORDING_SOURCE, RECORDING_TOPICS, MCAP_RECOVERY),
        (PUBLISHED_SOURCE, TREE_TOPICS, None),
        ({"kind": "toy", "path": "/t"}, {"frames": "frames.json"}, ROS1_SCAN),
        (RECORDING_SOURCE, RECORDING_TOPICS, SPLIT),
    ],
)
def test_documents_write_back_as_they_were_read(source, topics, recovery):
    doc = {**SEQ, "source": source, "topics": topics, "recovery": recovery}
    info = SequenceInfo.from_dict(doc)
    out = info.to_dict()
    for key in ("source", "topics", "recovery"):
        assert json.dumps(out[key]) == json.dumps(doc[key]), key
    assert isinstance(info.source, SourceInfo) and isinstance(info.topics, Topics)
    assert recovery is None or isinstance(info.recovery, Recovery)


def test_typed_fields_and_the_json_view_agree():
    info = SequenceInfo.from_dict(
        {**SEQ, "source": RECORDING_SOURCE, "topics": RECORDING_TOPICS, "recovery": MCAP_RECOVERY}
    )
    src = info.source
    assert src.window is not None and src.window.start_s == 0.5 and src.window.frames_outside == 3
    assert src["window"]["start_ns"] == 17 and src.get("frames") is None and "sha256" in src
    assert src.files[0].size == 10 and dict(src) == RECORDING_SOURCE
    assert (
        info.topics.localisation is not None
        and info.topics["localisation"]["type"] == "PoseStamped"
    )
    assert info.recovery is not None and info.recovery.truncated is not None
    assert info.recovery.truncated["bytes_lost"] == 60 and info.recovery.complete is False
    pub = SequenceInfo.from_dict({**SEQ, "source": PUBLISHED_SOURCE, "topics": TREE_TOPICS})
    assert pub.source.frames is not None and pub.source["frames"]["T_ego_gt"][0][2] == 1


def test_the_json_view_answers_as_a_mapping_does():
    src = SourceInfo(kind="mcap", path="/r.mcap")
    assert "sha256" not in src and src.get("sha256", 1) == 1 and list(src) == ["kind", "path"]
    with pytest.raises(KeyError):
        src["sha256"]
    assert len(Topics()) == 0 and "cameras" not in Topics()


def test_keys_a_later_version_adds_survive_and_the_documents_are_frozen():
    src = {**RECORDING_SOURCE, "host": "robot-3"}
    top = {**RECORDING_TOPICS, "imu": "/imu"}
    info = SequenceInfo.from_dict({**SEQ, "source": src, "topics": top})
    assert info.to_dict()["source"] == src and info.to_dict()["topics"] == top
    with pytest.raises(AttributeError):
        info.source.kind = "other"  # type: ignore[misc]
    with pytest.raises(TypeError):
        info.source["kind"] = "other"  # type: ignore[index]
