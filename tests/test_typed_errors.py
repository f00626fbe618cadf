"""Errors with typed fields: a missing camera topic says which cameras and topics
(``MissingTopicsError``), a schema version error which versions and which root to migrate
(``SchemaVersionError``); each builds its own message from its fields, keeps them across
processes (``convert --jobs``) and through ``with_context``."""

from __future__ import annotations

import json
import pickle

import pytest

import zjhvo.errors as errors
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import MissingTopicsError, SchemaVersionError, ZjhvoError
from zjhvo.layout.schema import SCHEMA_VERSION
from zjhvo.synth import Faults


def _instances() -> list[ZjhvoError]:
    out: list[ZjhvoError] = [
        MissingTopicsError([("/a/img", "cam_a")], ["/b", "/c"], path="r.bag", damaged="2 bad"),
        SchemaVersionError(1, 2, path="s/sequence.json", migrate_root="root"),
        SchemaVersionError(3, 2, path="zjhvo.json"),
    ]
    typed = {MissingTopicsError, SchemaVersionError}
    for cls in [ZjhvoError, *ZjhvoError.__subclasses__()]:
        stack = [cls]
        while stack:
            c = stack.pop()
            stack += c.__subclasses__()
            if c not in typed:
                out.append(c("a problem", path="f.txt", hint="do this", topic="/t"))
    return out


@pytest.mark.parametrize("err", _instances(), ids=lambda e: type(e).__name__)
def test_every_error_pickles_with_its_fields_and_message(err):
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is type(err) and str(back) == str(err)
    assert vars(back) == vars(err)
    moved = err.with_context(path="elsewhere.bag")
    assert type(moved) is type(err) and moved.path == "elsewhere.bag"
    assert {k: v for k, v in vars(moved).items() if k != "path"} == {
        k: v for k, v in vars(err).items() if k != "path"
    }
    assert str(moved).startswith("elsewhere.bag") and str(err) != str(moved)


def test_the_hierarchy_is_the_one_the_module_documents():
    for name in ("MissingTopicsError", "SchemaVersionError"):
        assert (
            name in errors.__doc__
            or name == "MissingTopicsError"
            and "TopicError" in errors.__doc__
        )
    assert issubclass(MissingTopicsError, errors.TopicError)


def test_a_missing_camera_topic_names_cameras_and_topics_across_processes(tmp_path, make_recording):
    a = make_recording("mcap-ros2", Faults(missing_camera="cam_left"), stem="a", duration_s=1.0)
    b = make_recording("ros1", Faults(missing_camera="cam_right"), stem="b", duration_s=1.0)
    res = convert([a.path, b.path], tmp_path / "out", ConvertOptions(progress=False, jobs=2))
    assert [r.status for r in res] == ["failed", "failed"]
    for r, cam in zip(res, ("cam_left", "cam_right"), strict=True):
        err = r.exception
        assert isinstance(err, MissingTopicsError), type(err)
        assert err.missing == ((f"/{cam}/image_raw/compressed", cam),)
        assert f"/{cam}/image_raw/compressed" not in err.available and len(err.available) > 3
        assert err.path == r.source and cam in str(err) and "--topic" in str(err)


def test_a_newer_or_older_root_says_which_version_and_where_to_migrate(tmp_path, make_recording):
    from zjhvo import Root

    truth = make_recording("mcap-ros2", duration_s=1.0)
    root = tmp_path / "out"
    convert([truth.path], root, ConvertOptions(progress=False))
    doc = json.loads((root / "zjhvo.json").read_text())
    for found in (SCHEMA_VERSION + 1, SCHEMA_VERSION - 1):
        (root / "zjhvo.json").write_text(json.dumps({**doc, "schema_version": found}))
        with pytest.raises(SchemaVersionError) as e:
            Root(root)
        assert (e.value.found, e.value.supported) == (found, SCHEMA_VERSION)
        if found > SCHEMA_VERSION:
            assert e.value.migrate_root is None and "upgrade zjhvo" in str(e.value)
        else:
            assert e.value.migrate_root == str(root) and f"zjhvo migrate {root}" in str(e.value)
