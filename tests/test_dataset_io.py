"""MCAP dataset layer: round trips, crash safety (kill -9, truncation, garbage), table, schemas."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from toolgrasp_cli.dataset import load_trials
from toolgrasp_cli.dataset.inspect import render, summarize
from toolgrasp_cli.dataset.mcap_io import (
    DatasetError,
    DatasetWriter,
    completed_ids,
    finalize,
    load_clouds,
    parts_dir,
    read_metadata,
    read_records,
)
from toolgrasp_cli.dataset.records import TrialRecord, trial_id
from toolgrasp_cli.geometry import BoxGeom

SHELF = [
    BoxGeom("floor", (0.19, 0.0, -0.01), (0.19, 0.2, 0.01)),
    BoxGeom("wall_right", (0.19, -0.2, 0.13), (0.19, 0.01, 0.13)),
]
META = {"config_digest": "abc123", "seed": "7", "grid": "d1: 5 x 4 x 3 x 10", "world.toml": "[a]\n"}


def make_record(i: int, *, n: int = 50, status: str = "ok", dataset: str = "d1") -> TrialRecord:
    """A hand-made trial: index i, deterministic clouds, every optional field exercised."""
    rng = np.random.default_rng(i)
    obj = ("crayons", "pencils", "book")[i % 3]
    action = f"a{i % 10 + 1}"
    state = {"x": 0.1 + 0.001 * i, "y": -0.02, "theta": 0.3, "h": 0.12, "w": 0.038, "d": 0.145}
    ok = status == "ok"
    return TrialRecord(
        trial_id=trial_id(dataset, obj, i % 4, i % 3, action, i),
        dataset=dataset,
        object=obj,
        position=i % 4,
        orientation=i % 3,
        action=action,
        repeat=i,
        seed=1000 + i,
        status=status,  # type: ignore[arg-type]
        index=i,
        reason="" if ok else "arm cannot reach the pre-push pose",
        drawn={"mass": 0.3, "friction": 0.9 + 0.01 * i},
        state=state,
        state_after={**state, "x": state["x"] + 0.05} if ok else None,
        available=ok,
        tool_path=[[0.0, -0.02, 0.04, 0.0, 0.5, 0.0], [0.06, -0.02, 0.04, 0.0, 0.5, 0.0]],
        graspable=i % 2 == 0,
        graspable_after=(i % 3 == 0) if ok else None,
        grasps=i % 5,
        grasps_after=(i % 4) if ok else None,
        grasp_list=[{"position": [0.1, 0.0, 0.1], "quat": [0.0, 0.0, 0.0, 1.0], "family": "front"}],
        grasp_list_after=[],
        grasp_success_after=None,
        timings={"act": 1.5, "perceive": 0.01, "sim_time": 4.0},  # simulated, not wall time
        config_digest="abc123",
        code_version="0.1.0",
        cloud=rng.random((n, 3), dtype=np.float32),
        cloud_after=rng.random((n + 3, 3), dtype=np.float32) if ok else None,
    )


def write_dataset(path: Path, records: list[TrialRecord]) -> None:
    with DatasetWriter(path, metadata=META, shelf=SHELF) as w:
        for r in records:
            w.write(r)


def chunk_spans(path: Path) -> list[tuple[int, int]]:
    """Byte spans (start, end) of each chunk (one per trial), from the file's own index."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    spans = [
        (c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in summary.chunk_indexes
    ]
    return sorted(spans)


def trial_ids_in_file(path: Path) -> list[str]:
    """Every /trial message of a finished file, read independently with mcap's own reader."""
    with open(path, "rb") as f:
        return [
            json.loads(m.data)["trial_id"]
            for _, _, m in make_reader(f).iter_messages(topics=["/trial"])
        ]


@pytest.fixture
def finished(tmp_path: Path) -> tuple[Path, list[TrialRecord]]:
    path = tmp_path / "d1.mcap"
    recs = [make_record(i, status="ok" if i % 4 else "unavailable") for i in range(8)]
    write_dataset(path, recs)
    assert finalize(path) == len(recs)
    return path, recs


def test_round_trip_with_clouds(finished: tuple[Path, list[TrialRecord]]) -> None:
    path, recs = finished
    assert not parts_dir(path).exists()
    res = read_records(path, with_clouds=True)
    assert res.problems == []
    assert [r.trial_id for r in res.records] == [r.trial_id for r in recs]
    for got, want in zip(res.records, recs, strict=True):
        assert got.to_json_dict() == want.to_json_dict()
        np.testing.assert_array_equal(got.cloud, want.cloud)
        if want.cloud_after is None:
            assert got.cloud_after is None
        else:
            assert got.cloud_after is not None and got.cloud_after.dtype == np.float32
            np.testing.assert_array_equal(got.cloud_after, want.cloud_after)
    clouds = load_clouds(path, [recs[1].trial_id])
    assert list(clouds) == [recs[1].trial_id]
    np.testing.assert_array_equal(clouds[recs[1].trial_id][0], recs[1].cloud)
    assert read_records(path).records[0].cloud is None  # clouds only on request


def foxglove_messages(path: Path, topics: list[str]) -> list[tuple[int, Any]]:
    """``(log_time, message)`` of the given protobuf topics, decoded by mcap's own protobuf
    decoder from the schemas stored in the file (as Foxglove reads them), not by our code."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [
            (m.log_time, decoded)
            for _, _, m, decoded in reader.iter_decoded_messages(topics, log_time_order=False)
        ]


def test_point_clouds_decode_with_their_schema(finished: tuple[Path, list[TrialRecord]]) -> None:
    """Each stored cloud is a ``foxglove.PointCloud`` of packed float32 x, y, z in the shelf
    frame, its points the trial's, stamped with its log time."""
    path, recs = finished
    for topic, attr, offset in (("/cloud/before", "cloud", 0), ("/cloud/after", "cloud_after", 1)):
        want = [r for r in recs if getattr(r, attr) is not None]
        got = foxglove_messages(path, [topic])
        assert len(got) == len(want) > 0
        for (t, msg), rec in zip(got, want, strict=True):
            assert msg.DESCRIPTOR.full_name == "foxglove.PointCloud"
            assert t == rec.index * 10**9 + offset * 500_000_000
            assert (msg.timestamp.seconds, msg.timestamp.nanos) == divmod(t, 10**9)
            assert msg.frame_id == "shelf" and msg.point_stride == 12
            assert [(f.name, f.offset, f.type) for f in msg.fields] == [
                ("x", 0, 7),  # 7: FLOAT32 in the schema's enum
                ("y", 4, 7),
                ("z", 8, 7),
            ]
            pts = np.frombuffer(msg.data, dtype="<f4").reshape(-1, 3)
            np.testing.assert_array_equal(pts, getattr(rec, attr))
            assert len(pts) == (50 if offset == 0 else 53)


def test_metadata_round_trip(finished: tuple[Path, list[TrialRecord]]) -> None:
    path, _ = finished
    assert read_metadata(path) == META
    res = read_records(path)
    assert res.metadata == META
    assert res.collection["shards"] == "1"
    assert res.collection["started_at"] <= res.collection["finished_at"]


def test_timeline_and_schemas(finished: tuple[Path, list[TrialRecord]]) -> None:
    """Log times follow the grid index; the Foxglove channels are protobuf with the SDK's own
    schemas, and every message decodes with them; ``/trial`` is JSON valid under its schema."""
    jsonschema = pytest.importorskip("jsonschema")
    import foxglove.messages as fm

    path, recs = finished
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {
            "toolgrasp.Trial",
            "foxglove.PointCloud",
            "foxglove.SceneUpdate",
            "foxglove.FrameTransform",
        }
        for sdk_type in (fm.PointCloud, fm.SceneUpdate, fm.FrameTransform):
            sdk = sdk_type.get_schema()
            stored = schemas[sdk.name]
            assert (stored.encoding, stored.data) == ("protobuf", sdk.data)
        encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
        assert encodings == {
            "/trial": "json",
            "/cloud/before": "protobuf",
            "/cloud/after": "protobuf",
            "/scene": "protobuf",
            "/tf": "protobuf",
        }
        trial = schemas["toolgrasp.Trial"]
        assert trial.encoding == "jsonschema"
        validator = jsonschema.Draft202012Validator(json.loads(trial.data))
        for _, _, msg in reader.iter_messages(topics=["/trial"]):
            validator.validate(json.loads(msg.data))
    seen: dict[str, list[int]] = {"/trial": [m.log_time for m in _messages(path, "/trial")]}
    for topic in ("/cloud/before", "/cloud/after", "/scene", "/tf"):
        seen[topic] = [t for t, _ in foxglove_messages(path, [topic])]
    idx = [r.index for r in recs]
    assert seen["/trial"] == [i * 10**9 for i in idx]
    assert seen["/cloud/before"] == [i * 10**9 for i in idx]
    n_after = [r.index for r in recs if r.cloud_after is not None]
    assert seen["/cloud/after"] == [i * 10**9 + 500_000_000 for i in n_after]
    both = [t for i in idx for t in (i * 10**9, i * 10**9 + 500_000_000)]
    assert seen["/scene"] == both
    assert sorted(set(seen["/tf"])) == both


def test_channels_are_as_the_foxglove_sdk_records_them(
    finished: tuple[Path, list[TrialRecord]], tmp_path: Path
) -> None:
    """Our writer registers each Foxglove channel as the SDK's own MCAP recorder does (schema
    name, encoding and bytes; message encoding), so Foxglove reads them as it reads the SDK's."""
    import foxglove
    import foxglove.messages as fm
    from foxglove.channels import FrameTransformChannel, PointCloudChannel, SceneUpdateChannel

    sdk_file = tmp_path / "sdk.mcap"
    ctx = foxglove.Context()
    with foxglove.open_mcap(sdk_file, context=ctx):
        PointCloudChannel("/cloud/before", context=ctx).log(fm.PointCloud(), log_time=1)
        SceneUpdateChannel("/scene", context=ctx).log(fm.SceneUpdate(), log_time=1)
        FrameTransformChannel("/tf", context=ctx).log(fm.FrameTransform(), log_time=1)

    def channels(path: Path) -> dict[str, tuple[str, str, bytes, str]]:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        out = {}
        for c in summary.channels.values():
            s = summary.schemas[c.schema_id]
            out[c.topic] = (s.name, s.encoding, s.data, c.message_encoding)
        return out

    sdk, ours = channels(sdk_file), channels(finished[0])
    assert set(sdk) == {"/cloud/before", "/scene", "/tf"}
    for topic, record in sdk.items():
        assert ours[topic] == record
    assert ours["/cloud/after"] == ours["/cloud/before"]


def _messages(path: Path, topic: str) -> list[Any]:
    with open(path, "rb") as f:
        return [m for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def test_scene_content(finished: tuple[Path, list[TrialRecord]]) -> None:
    path, recs = finished
    scenes = foxglove_messages(path, ["/scene"])
    tfs = [m for _, m in foxglove_messages(path, ["/tf"])]
    t, first = scenes[0]
    assert t == 0 and first.DESCRIPTOR.full_name == "foxglove.SceneUpdate"
    assert [(d.type, d.id) for d in first.deletions] == [(1, "")]  # ALL: one trial at a time
    ents = {e.id: e for e in first.entities}
    assert set(ents) == {"shelf", "box_before", "tool_path", "grasps"}
    assert {e.frame_id for e in first.entities} == {"shelf"}
    assert len(ents["shelf"].cubes) == len(SHELF)
    size = ents["shelf"].cubes[0].size
    assert (size.x, size.y, size.z) == pytest.approx((0.38, 0.4, 0.02))
    (cube,) = ents["box_before"].cubes
    s = recs[0].state
    assert s is not None
    assert (cube.size.x, cube.size.y, cube.size.z) == (s["d"], s["w"], s["h"])
    p, o = cube.pose.position, cube.pose.orientation
    assert (p.x, p.y, p.z) == (s["x"], s["y"], s["h"] / 2)
    assert math.isclose(2 * math.atan2(o.z, o.w), s["theta"])
    (line,) = ents["tool_path"].lines
    assert [(q.x, q.y, q.z) for q in line.points] == [tuple(w[:3]) for w in recs[0].tool_path]
    assert len(ents["grasps"].arrows) == len(recs[0].grasp_list) == 1
    assert "box_after" not in {e.id for e in scenes[1][1].entities}  # unavailable: no after
    t, after = scenes[3]  # trial 1 after its action
    after_ents = {e.id: e for e in after.entities}
    assert t == 1_500_000_000 and recs[1].state_after is not None
    assert after_ents["box_after"].cubes[0].pose.position.x == recs[1].state_after["x"]
    assert not after_ents["grasps"].arrows  # no grasp listed after
    assert {(m.parent_frame_id, m.child_frame_id) for m in tfs} == {
        ("world", "shelf"),
        ("shelf", "object"),
    }
    obj = next(m for m in tfs if m.child_frame_id == "object")
    assert (obj.translation.x, obj.translation.y) == (s["x"], s["y"])


def test_table(finished: tuple[Path, list[TrialRecord]], tmp_path: Path) -> None:
    path, recs = finished
    other = tmp_path / "d2.mcap"
    write_dataset(other, [make_record(i, dataset="d2") for i in (3, 1, 2)])
    finalize(other)
    df = load_trials([other, path])
    assert list(df["dataset"]) == ["d1"] * 8 + ["d2"] * 3
    assert list(df["index"]) == [*range(8), 1, 2, 3]
    for col in ("trial_id", "x_after", "graspable_after", "drawn_mass", "t_act", "t_perceive"):
        assert col in df.columns
    assert df["index"].dtype == np.int64 and df["seed"].dtype == np.int64
    assert df["available"].dtype == bool
    assert df["graspable_after"].dtype == pd.BooleanDtype()
    assert df["grasps_after"].dtype == pd.Int64Dtype()
    unavailable = df[df["status"] == "unavailable"]
    assert unavailable["x"].notna().all() and unavailable["x_after"].isna().all()
    assert unavailable["graspable_after"].isna().all()
    assert df.loc[0, "n_points"] == 50 and df.loc[1, "n_points_after"] == 53
    after = recs[1].state_after
    assert after is not None and math.isclose(float(df["x_after"].iloc[1]), after["x"])


def test_trials_and_their_clouds_in_one_read(
    finished: tuple[Path, list[TrialRecord]], tmp_path: Path
) -> None:
    """``load_trials_and_clouds``: the table of ``load_trials`` and, by trial id, the before
    clouds of ``load_clouds``, read in one pass over each file; where two files hold a trial
    id, the later file's cloud wins."""
    from toolgrasp_cli.dataset.table import load_trials_and_clouds

    path, recs = finished
    other = tmp_path / "again.mcap"
    moved = [make_record(i) for i in (1, 2)]
    for r in moved:
        assert r.cloud is not None
        r.cloud = r.cloud + np.float32(0.5)
    write_dataset(other, moved)
    finalize(other)
    df, clouds = load_trials_and_clouds([path, other])
    pd.testing.assert_frame_equal(df, load_trials([path, other]))
    want = {t: b for p in (path, other) for t, (b, _a) in load_clouds(p).items() if b is not None}
    assert set(clouds) == set(want) == {r.trial_id for r in recs}
    for tid, cloud in clouds.items():
        assert cloud.dtype == np.float32
        np.testing.assert_array_equal(cloud, want[tid])
    np.testing.assert_array_equal(clouds[moved[0].trial_id], moved[0].cloud)


def test_empty_table_has_columns(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    write_dataset(path, [])
    assert finalize(path) == 0
    df = load_trials(path)
    assert len(df) == 0 and "graspable_after" in df.columns


def test_missing_and_non_mcap_raise(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such dataset"):
        read_records(tmp_path / "nope.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_text("hello, not a dataset\n")
    with pytest.raises(DatasetError, match="not an MCAP file"):
        load_trials(bad)
    assert completed_ids(tmp_path / "nope.mcap") == set()


def test_resume_writers_and_unfinished_collection(tmp_path: Path) -> None:
    path = tmp_path / "d1.mcap"
    recs = [make_record(i) for i in range(6)]
    write_dataset(path, recs[:3])
    assert completed_ids(path) == {r.trial_id for r in recs[:3]}
    write_dataset(path, recs[3:])
    shards = sorted(p.name for p in parts_dir(path).iterdir())
    assert shards == ["shard-0000.mcap", "shard-0001.mcap"]
    res = read_records(path)
    assert len(res.records) == 6
    assert any("collection unfinished" in p for p in res.problems)
    assert finalize(path) == 6
    assert trial_ids_in_file(path) == [r.trial_id for r in recs]


def test_finalize_killed_before_cleanup_is_rerun_safely(tmp_path: Path) -> None:
    """Final file written but the parts folder still there (kill after the rename): re-run."""
    path = tmp_path / "d1.mcap"
    recs = [make_record(i) for i in range(5)]
    write_dataset(path, recs[:3])
    saved = tmp_path / "saved.parts"
    shutil.copytree(parts_dir(path), saved)
    finalize(path)
    shutil.copytree(saved, parts_dir(path))  # as if the kill came before rmtree
    write_dataset(path, recs[3:])  # and collection resumed
    Path(f"{path}.tmp").write_bytes(b"\x89MCAP0\r\n half a merge")  # a stale merge
    assert completed_ids(path) == {r.trial_id for r in recs}
    assert finalize(path) == 5
    assert trial_ids_in_file(path) == [r.trial_id for r in recs]
    assert read_records(path).collection["shards"] == "2"  # shard-0000 counted once
    assert finalize(path) == 5  # nothing left to merge: a no-op


def test_finalize_refuses_mixed_configs(tmp_path: Path) -> None:
    path = tmp_path / "d1.mcap"
    write_dataset(path, [make_record(0)])
    with DatasetWriter(path, metadata={**META, "config_digest": "other"}) as w:
        w.write(make_record(1))
    with pytest.raises(DatasetError, match="different configs"):
        finalize(path)


_CHILD = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {tests!r})
    from test_dataset_io import META, SHELF, make_record
    from toolgrasp_cli.dataset.mcap_io import DatasetWriter
    w = DatasetWriter({path!r}, metadata=META, shelf=SHELF)
    for i in range({n}):
        w.write(make_record(i))
        print(i, flush=True)
        if i >= 4:
            time.sleep(0.05)
    time.sleep(60)
    """
)


def test_kill_9_then_resume(tmp_path: Path) -> None:
    path = tmp_path / "d1.mcap"
    n = 12
    code = _CHILD.format(tests=str(Path(__file__).parent), path=str(path), n=n)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    child = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert child.stdout is not None
        flushed = [int(child.stdout.readline()) for _ in range(6)]
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    tmp_shards = list(parts_dir(path).glob("*.mcap.tmp"))
    assert len(tmp_shards) == 1  # the killed writer never finished its shard
    recs = [make_record(i) for i in range(n)]
    done = completed_ids(path)
    assert {recs[i].trial_id for i in flushed} <= done <= {r.trial_id for r in recs}
    res = read_records(path, with_clouds=True)
    assert any("unfinished file" in p or "truncated" in p for p in res.problems)
    np.testing.assert_array_equal(res.records[0].cloud, recs[0].cloud)
    write_dataset(path, [r for r in recs if r.trial_id not in done])
    assert finalize(path) == n
    assert trial_ids_in_file(path) == [r.trial_id for r in recs]
    assert not parts_dir(path).exists()


def test_truncated_file_is_salvaged(
    finished: tuple[Path, list[TrialRecord]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, recs = finished
    data = path.read_bytes()
    ends = [e for _, e in chunk_spans(path)]
    cut_points = [
        ends[0] - 1,
        ends[0],
        ends[2] + 10,
        (ends[4] + ends[5]) // 2,
        ends[-1],
        len(data) - 5,
    ]
    for cut in cut_points:
        bad = tmp_path / f"cut{cut}.mcap"
        bad.write_bytes(data[:cut])
        expected = sum(e <= cut for e in ends)
        res = read_records(bad, with_clouds=True)
        assert [r.trial_id for r in res.records] == [r.trial_id for r in recs[:expected]], cut
        assert len(res.problems) == 1 and f"recovered {expected} trials" in res.problems[0]
        assert str(bad) in res.problems[0]
        df = load_trials(bad)
        err = capsys.readouterr().err
        assert len(df) == expected
        assert err.startswith(f"warning: {bad}: ") and "Traceback" not in err
        assert completed_ids(bad) == {r.trial_id for r in recs[:expected]}


def test_garbage_in_the_middle(finished: tuple[Path, list[TrialRecord]], tmp_path: Path) -> None:
    path, recs = finished
    data = path.read_bytes()
    spans = chunk_spans(path)
    cases = {  # name: (first damaged byte, last damaged byte, trials lost)
        "inside chunk 3": (spans[3][0] + 200, spans[3][0] + 263, {3}),
        "across chunks 4 and 5": (spans[4][1] - 30, spans[5][0] + 30, {4, 5}),
        "first chunk (schemas and channels)": (spans[0][0] + 100, spans[0][0] + 163, {0}),
        "chunk header": (spans[6][0], spans[6][0] + 20, {6}),
    }
    rng = np.random.default_rng(0)
    for name, (lo, hi, lost) in cases.items():
        bad_bytes = bytearray(data)
        bad_bytes[lo : hi + 1] = rng.integers(0, 256, hi + 1 - lo, dtype=np.uint8).tobytes()
        bad = tmp_path / "garbage.mcap"
        bad.write_bytes(bad_bytes)
        res = read_records(bad, with_clouds=True)
        want = [r.trial_id for i, r in enumerate(recs) if i not in lost]
        assert [r.trial_id for r in res.records] == want, name
        assert len(res.problems) == 1 and "damaged" in res.problems[0], name
        assert f"recovered {len(want)} trials" in res.problems[0]
        got = {r.trial_id: r for r in res.records}
        np.testing.assert_array_equal(got[recs[7].trial_id].cloud, recs[7].cloud)


def test_empty_shard_from_a_kill_at_start(tmp_path: Path) -> None:
    path = tmp_path / "d1.mcap"
    write_dataset(path, [make_record(0)])
    (parts_dir(path) / "shard-0001.mcap.tmp").write_bytes(b"")
    res = read_records(path)
    assert len(res.records) == 1
    assert any("shard-0001.mcap.tmp: empty file; recovered 0 trials" in p for p in res.problems)
    assert finalize(path) == 1


def test_writer_closes_shard_on_exception(tmp_path: Path) -> None:
    path = tmp_path / "d1.mcap"
    with pytest.raises(RuntimeError, match="boom"), DatasetWriter(path, metadata=META) as w:
        w.write(make_record(0))
        raise RuntimeError("boom")
    assert [p.name for p in parts_dir(path).iterdir()] == ["shard-0000.mcap"]
    assert trial_ids_in_file(parts_dir(path) / "shard-0000.mcap") == [make_record(0).trial_id]


def test_non_finite_and_numpy_values_are_written(tmp_path: Path) -> None:
    path = tmp_path / "d1.mcap"
    rec = make_record(0)
    rec.state = {k: np.float64(v) for k, v in (rec.state or {}).items()}
    rec.drawn = {"mass": float("nan")}
    rec.graspable = np.bool_(True)  # type: ignore[assignment]
    rec.grasps = np.int64(3)  # type: ignore[assignment]
    write_dataset(path, [rec])
    got = read_records(path).records[0]
    assert got.drawn == {"mass": None} and got.graspable is True and got.grasps == 3
    assert load_trials(path)["drawn_mass"].isna().all()


def test_inspect_summary(finished: tuple[Path, list[TrialRecord]]) -> None:
    path, recs = finished
    s = summarize(path)
    assert s.n_trials == len(recs) and s.problems == []
    assert s.by_status == {"ok": 6, "unavailable": 2}
    assert sum(s.by_object.values()) == len(recs)
    assert list(s.by_action)[:2] == ["a1", "a2"]
    assert s.config_digest == "abc123" and s.seed == "7"
    assert s.compute_seconds == pytest.approx(1.51 * len(recs))
    assert s.wall_seconds is not None and s.wall_seconds >= 0
    from rich.console import Console

    console = Console(record=True, width=100)
    console.print(render(s))
    text = console.export_text()
    assert "Trials per action" in text and "abc123" in text


@pytest.mark.parametrize(
    ("approach", "closing"),
    [
        ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
        ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
        ((0.6, 0.8, 0.0), (0.0, 0.0, 1.0)),
    ],
)
def test_grasp_arrows_point_along_the_approach(
    approach: tuple[float, float, float], closing: tuple[float, float, float], tmp_path: Path
) -> None:
    """Foxglove draws an arrow along its pose's +x: that must be the grasp's approach (the TCP
    frame's +z), the head ending at the grasp (a front grasp's arrow pointed down before).
    Checked on the stored scene, decoded with its protobuf schema."""
    from toolgrasp_cli.world.robot import hand_from_axes

    h = hand_from_axes([0.1, 0.0, 0.05], approach, closing)
    rec = make_record(0)
    rec.grasp_list = [{"position": list(h.position), "quat": list(h.quat)}]
    path = tmp_path / "g.mcap"
    write_dataset(path, [rec])
    _, scene = foxglove_messages(parts_dir(path) / "shard-0000.mcap", ["/scene"])[0]
    (arrow,) = next(e for e in scene.entities if e.id == "grasps").arrows
    o = arrow.pose.orientation
    qx, qy, qz, qw = o.x, o.y, o.z, o.w
    x_axis = np.array(
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qz * qw), 2 * (qx * qz - qy * qw)]
    )
    assert np.allclose(x_axis, approach, atol=1e-9)
    tail = np.array([arrow.pose.position.x, arrow.pose.position.y, arrow.pose.position.z])
    length = arrow.shaft_length + arrow.head_length
    assert length > 0.05
    assert np.allclose(tail + length * np.asarray(approach), h.position, atol=1e-9)


LEGACY = Path(__file__).parent / "data" / "legacy-json.mcap"
"""A dataset as the code before the Foxglove SDK wrote it (commit f5424a4): JSON-encoded Foxglove
channels with vendored JSON schemas. ``write_dataset`` then ``finalize`` of :func:`legacy_records`,
by that commit's ``make_record``, which is this one's."""


def legacy_records() -> list[TrialRecord]:
    return [make_record(i, n=8, status="unavailable" if i == 1 else "ok") for i in range(3)]


def test_datasets_written_before_are_read(tmp_path: Path) -> None:
    """Trials and clouds of a JSON-encoded dataset, also when its schema and channel records are
    lost (the first chunk damaged: the encoding is then told by the message's bytes)."""
    with open(LEGACY, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert {c.message_encoding for c in summary.channels.values()} == {"json"}
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
    want = legacy_records()
    res = read_records(LEGACY, with_clouds=True)
    assert res.problems == [] and res.metadata == META
    assert [r.to_json_dict() for r in res.records] == [r.to_json_dict() for r in want]
    for got, rec in zip(res.records, want, strict=True):
        np.testing.assert_array_equal(got.cloud, rec.cloud)
        if rec.cloud_after is None:
            assert got.cloud_after is None
        else:
            np.testing.assert_array_equal(got.cloud_after, rec.cloud_after)
    assert list(load_trials(LEGACY)["trial_id"]) == [r.trial_id for r in want]
    data = bytearray(LEGACY.read_bytes())
    start = chunk_spans(LEGACY)[0][0]
    data[start + 100 : start + 164] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data)
    res = read_records(bad, with_clouds=True)
    assert [r.trial_id for r in res.records] == [r.trial_id for r in want[1:]]
    np.testing.assert_array_equal(res.records[1].cloud_after, want[2].cloud_after)


def test_merge_re_encodes_datasets_written_before(tmp_path: Path) -> None:
    """A collection resumed on a JSON-encoded dataset: the merged file has one encoding a topic
    (protobuf for Foxglove's), and the old trials' messages are those this code writes."""
    path = tmp_path / "d1.mcap"
    shutil.copy(LEGACY, path)
    write_dataset(path, [make_record(i) for i in (3, 4)])
    assert finalize(path) == 5
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
    assert encodings == {t: "json" if t == "/trial" else "protobuf" for t in encodings}
    assert len(encodings) == 5
    fresh = tmp_path / "fresh.mcap"
    write_dataset(fresh, legacy_records())
    finalize(fresh)
    topics = ["/cloud/before", "/cloud/after", "/scene", "/tf"]

    def stored(p: Path) -> list[tuple[str, int, bytes]]:
        with open(p, "rb") as f:
            reader = make_reader(f)
            return [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages(topics)]

    merged = stored(path)
    assert len(foxglove_messages(path, topics)) == len(merged)  # every message decodes
    assert [m for m in merged if m[1] < 3 * 10**9] == stored(fresh)  # the very bytes
    res = read_records(path, with_clouds=True)
    assert res.problems == [] and len(res.records) == 5
    np.testing.assert_array_equal(res.records[2].cloud_after, legacy_records()[2].cloud_after)
