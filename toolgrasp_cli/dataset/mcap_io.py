"""Trial datasets as MCAP files: crash-safe sharded writing, salvaging reads, atomic finalize.

A collection into ``datasets/d1.mcap`` writes shards ``d1.mcap.parts/shard-0000.mcap.tmp``,
renamed to ``.mcap`` when a :class:`DatasetWriter` closes. Every trial ends its own chunk (the
writer flushes after each trial), so a ``kill -9`` loses at most the trial being written.
:func:`finalize` merges the final file and all shards into ``d1.mcap`` (deduplicated by
``trial_id``, sorted by grid index) with one atomic rename, and only then removes the parts folder.

Per trial, in file order: ``/cloud/before`` and ``/scene`` and ``/tf`` at ``index`` seconds, the
same three at ``index + 0.5`` s for the after state, and last the ``/trial`` JSON. Writing the trial
message last means a recovered trial message implies that its clouds were recovered too (chunks are
read in order), and a trial counts as stored exactly when its ``/trial`` message is complete.
The Foxglove channels are protobuf, with the Foxglove SDK's schemas (``dataset/foxglove.py``);
``/trial`` is JSON with the project's own schema (``schemas/toolgrasp.Trial.json``). Files written
before held JSON-encoded Foxglove channels: they are read as they are, and a merge re-encodes
their messages, so a finalized file has one encoding a topic.

Reading never trusts the footer: records are walked from the start, each chunk is CRC-checked, and
after damaged bytes the walk resynchronises on the next well-formed chunk. (``NonSeekingReader``
stops at the first bad record, so it would lose every trial after a corrupt chunk.)
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import mmap
import os
import re
import shutil
import struct
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import resources
from io import BytesIO
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, NamedTuple

import foxglove.messages as fm
import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

from toolgrasp_cli.dataset.foxglove import (
    cloud_msg,
    decode_cloud,
    json_to_protobuf,
    scene_msg,
    shelf_cubes,
    tf_msgs,
)
from toolgrasp_cli.dataset.records import TRIAL_SCHEMA_NAME, TrialRecord, dumps

if TYPE_CHECKING:
    from toolgrasp_cli.geometry import BoxGeom

__all__ = [
    "DatasetError",
    "DatasetWriteError",
    "DatasetWriter",
    "ReadResult",
    "collection_lock",
    "completed_ids",
    "finalize",
    "load_clouds",
    "parts_dir",
    "read_metadata",
    "read_records",
]

MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "toolgrasp-dataset/1"
CONFIG_METADATA = "toolgrasp.config"
SHARD_METADATA = "toolgrasp.shard"
SHARD_CLOSED_METADATA = "toolgrasp.shard.closed"
COLLECTION_METADATA = "toolgrasp.collection"
NS_PER_TRIAL = 1_000_000_000
AFTER_OFFSET_NS = 500_000_000
_CHUNK_SIZE = 64 * 2**20  # larger than any trial: chunks end only at the per-trial flush

# Schemas and channels are always registered in this order, so ids are fixed: a salvage that lost
# the first chunk (which carries the schema and channel records) still knows every channel's topic.
# (Files written before, with JSON-encoded Foxglove channels, have the same ids.)
_FOXGLOVE_TYPES: tuple[type, ...] = (fm.PointCloud, fm.SceneUpdate, fm.FrameTransform)
_CHANNELS: tuple[tuple[str, int], ...] = (  # topic, 1-based schema id: /trial's, then the above
    ("/trial", 1),
    ("/cloud/before", 2),
    ("/cloud/after", 2),
    ("/scene", 3),
    ("/tf", 4),
)
_FALLBACK_TOPICS = {i + 1: topic for i, (topic, _) in enumerate(_CHANNELS)}
_TOPIC_TYPES = {topic: _FOXGLOVE_TYPES[sid - 2] for topic, sid in _CHANNELS if sid > 1}
"""The SDK message type of each Foxglove topic (``/trial`` is the project's own JSON)."""
_SHARD_RE = re.compile(r"^shard-(\d+)\.mcap(\.tmp)?$")
_SKIP_OPCODES = {Opcode.MESSAGE_INDEX, Opcode.ATTACHMENT}


class DatasetError(ValueError):
    """A dataset path is missing, is not MCAP, or cannot be finalized; the message is one line."""


class DatasetWriteError(DatasetError):
    """The OS refused a write (disk full, quota, I/O error); what was flushed before is kept."""

    def __init__(self, message: str, errno: int | None = None) -> None:
        super().__init__(message)
        self.errno = errno


def _open_out(path: Path, flags: int) -> IO[bytes]:
    """The file an :class:`_McapOut` writes (one place, so tests can make the disk full)."""
    return os.fdopen(os.open(path, flags, 0o644), "wb")


def _free_bytes(folder: Path) -> int:
    return shutil.disk_usage(folder).free


@dataclass
class ReadResult:
    """Trials recovered from a dataset, and one line per problem met on the way."""

    records: list[TrialRecord]
    problems: list[str] = field(default_factory=list)
    metadata: dict[str, str] = field(default_factory=dict)
    """The ``toolgrasp.config`` metadata (config texts, digest, seed, code version, ...)."""
    collection: dict[str, str] = field(default_factory=dict)
    """When the collection ran: ``started_at``, ``finished_at`` (ISO 8601, UTC), ``shards`` (count),
    ``shard_list`` (JSON list of [name, opened_at])."""
    point_counts: dict[str, tuple[int, int]] = field(default_factory=dict)
    """Stored cloud sizes (before, after) by trial id, known even when clouds are not loaded."""
    before_clouds: dict[str, NDArray[np.float32]] = field(default_factory=dict)
    """The before clouds by trial id, where ``read_records(..., before_clouds=True)`` asked for
    them beside records without clouds."""


def parts_dir(path: str | Path) -> Path:
    """The folder of shards that a collection into ``path`` writes: ``<path>.parts``."""
    return Path(f"{path}.parts")


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _trial_schema() -> bytes:
    """The ``toolgrasp.Trial`` JSON schema, compact (the one schema the project keeps)."""
    path = resources.files("toolgrasp_cli.dataset").joinpath("schemas", "toolgrasp.Trial.json")
    return json.dumps(json.loads(path.read_text()), separators=(",", ":")).encode()


def _encoding(channel_encoding: str | None, data: bytes) -> str:
    """A message's encoding: its channel's, or for a message whose channel record was lost (it is
    ours: fixed ids) what its first byte says: our JSON starts with ``{``, which no protobuf
    message of ours can (it would open a group in field 15)."""
    if channel_encoding is not None:
        return channel_encoding
    return "json" if data[:1] == b"{" else "protobuf"


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def collection_lock(path: str | Path) -> Iterator[Path]:
    """Hold ``<path>.lock`` (an exclusive ``flock``) while one collection writes ``path``.

    A second collection on the same path is refused at once with :class:`DatasetError` naming
    the holder's pid. The kernel drops the lock when its holder dies, even by ``kill -9``, so it
    is never stale; the file is removed on release (an inode check makes that race-free).
    """
    lock = Path(f"{path}.lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)  # not inherited by workers
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise DatasetError(
                f"{path}: another collection (pid {holder}) is writing it; wait for it to end "
                "or use another --out"
            ) from None
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed the file as we opened it: lock the new one
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield lock
    finally:
        with contextlib.suppress(OSError):
            lock.unlink()
        os.close(fd)


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


class _McapOut:
    """An MCAP file with toolgrasp's schemas and channels, opened exclusively (never overwrites)."""

    def __init__(self, path: Path, *, overwrite: bool = False) -> None:
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self.path = path
        self._file: IO[bytes] = _open_out(path, flags)
        self._writer = Writer(self._file, chunk_size=_CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=LIBRARY)
        self.good_size = 0
        """Bytes known to be written whole: the file ends at a record boundary here."""
        schema_ids = [
            self._writer.register_schema(TRIAL_SCHEMA_NAME, "jsonschema", _trial_schema())
        ]
        for t in _FOXGLOVE_TYPES:
            s = t.get_schema()  # type: ignore[attr-defined]
            schema_ids.append(self._writer.register_schema(s.name, s.encoding, s.data))
        self._channels: dict[str, int] = {}
        for topic, schema_id in _CHANNELS:
            encoding = "json" if schema_id == 1 else "protobuf"
            cid = self._writer.register_channel(topic, encoding, schema_ids[schema_id - 1])
            self._channels[topic] = cid
        assert {v: k for k, v in self._channels.items()} == _FALLBACK_TOPICS

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)
        self.flush()

    def add(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int) -> None:
        self._writer.add_message(self._channels[topic], log_time_ns, data, publish_time_ns)

    def flush(self) -> None:
        """End the chunk and push it to the OS: it survives a kill of this process."""
        self._writer.flush()
        self.good_size = self._file.tell()

    def finish(self) -> None:
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def abandon(self) -> None:
        """Close without finishing, then cut what a failed write left after the last flush."""
        with contextlib.suppress(OSError):  # the buffer's flush fails again on a full disk
            self._file.close()
        with contextlib.suppress(OSError):
            if os.path.getsize(self.path) > self.good_size:
                os.truncate(self.path, self.good_size)


class DatasetWriter:
    """Writes trials into a new shard of the collection for ``path``; a context manager.

    Each :meth:`write` stores one trial and flushes it. Closing (also on an exception) finishes
    the MCAP file and renames ``shard-NNNN.mcap.tmp`` to ``.mcap``; :func:`finalize` later merges
    the shards into ``path``. Several writers in sequence on the same path are fine (resume); run
    one at a time.
    """

    def __init__(
        self, path: str | Path, *, metadata: dict[str, str], shelf: Sequence[BoxGeom] = ()
    ) -> None:
        for k, v in metadata.items():
            if not isinstance(k, str) or not isinstance(v, str):
                raise TypeError(f"metadata must map str to str; got {k!r}: {type(v).__name__}")
        self.path = Path(path)
        parts = parts_dir(self.path)
        parts.mkdir(parents=True, exist_ok=True)
        n = max((s[0] for s in _shards(parts)), default=-1) + 1
        while True:  # exclusive create: a shard that exists is never overwritten
            tmp = parts / f"shard-{n:04d}.mcap.tmp"
            try:
                out = _McapOut(tmp)
                break
            except FileExistsError:
                n += 1
            except OSError as exc:
                tmp.unlink(missing_ok=True)
                raise DatasetWriteError(
                    f"{tmp}: cannot write ({exc.strerror or exc})", exc.errno
                ) from None
        self._out: _McapOut | None = out
        self.shard_path = tmp
        self.count = 0
        self._shelf = shelf_cubes(shelf)
        try:
            out.metadata(CONFIG_METADATA, sealed(metadata))
            out.metadata(SHARD_METADATA, {"shard": tmp.name, "opened_at": _now()})
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        """A write failed: keep the trials flushed so far (the shard is cut back to its last
        whole chunk, and read as an unfinished shard), drop a shard that holds none, and raise
        :class:`DatasetWriteError`."""
        out, self._out = self._out, None
        if out is not None:
            out.abandon()
        if self.count == 0:
            self.shard_path.unlink(missing_ok=True)
        raise DatasetWriteError(
            f"{self.shard_path}: cannot write ({exc.strerror or exc}); the {self.count} trials "
            "written before are kept",
            exc.errno,
        ) from None

    def write(self, rec: TrialRecord) -> None:
        """Store one trial (clouds, scene, transforms, then the trial JSON) and flush it."""
        if self._out is None:
            raise RuntimeError(f"{self.shard_path}: writer is closed")
        if not rec.trial_id or rec.index < 0:
            raise ValueError(
                f"trial needs an id and an index >= 0, got {rec.trial_id!r}, {rec.index}"
            )
        out = self._out
        t0 = rec.index * NS_PER_TRIAL
        try:
            for after, ns in ((False, t0), (True, t0 + AFTER_OFFSET_NS)):
                cloud = rec.cloud_after if after else rec.cloud
                if cloud is not None:
                    topic = "/cloud/after" if after else "/cloud/before"
                    out.add(topic, ns, cloud_msg(cloud, ns).encode(), ns)
                out.add("/scene", ns, scene_msg(rec, ns, self._shelf, after).encode(), ns)
                state = rec.state_after if after else rec.state
                for msg in tf_msgs(state, ns):
                    out.add("/tf", ns, msg.encode(), ns)
            out.add("/trial", t0, dumps(rec.to_json_dict()), t0)
            out.flush()
        except OSError as exc:
            self._fail(exc)
        self.count += 1

    def close(self) -> None:
        """Finish the shard and give it its final name; idempotent."""
        if self._out is None:
            return
        try:
            self._out.metadata(
                SHARD_CLOSED_METADATA, {"closed_at": _now(), "trials": str(self.count)}
            )
            self._out.finish()
        except OSError as exc:
            self._fail(exc)
        self._out = None
        final = self.shard_path.with_suffix("")  # drop ".tmp"
        os.replace(self.shard_path, final)
        _fsync_dir(final.parent)
        self.shard_path = final

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Reading and salvage
# --------------------------------------------------------------------------------------------


class _Raw(NamedTuple):
    """A message kept as it was stored."""

    topic: str
    log_time: int
    publish_time: int
    data: bytes
    encoding: str
    """``json`` or ``protobuf`` (:func:`_encoding`)."""


@dataclass
class _Group:
    """One trial as found in a file: its JSON, and the raw messages kept (file order)."""

    trial: dict[str, Any]
    raw: list[_Raw]


@dataclass
class _Scan:
    path: Path
    groups: list[_Group] = field(default_factory=list)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    issues: list[str] = field(default_factory=list)
    is_mcap: bool = True
    library: str | None = None
    """The writer named in the MCAP header (``None`` when the header was not read)."""

    def problem(self) -> str | None:
        if not self.issues:
            return None
        return f"{self.path}: {'; '.join(self.issues)}; recovered {len(self.groups)} trials"

    def meta(self, name: str) -> dict[str, str] | None:
        return next((d for n, d in self.metadata if n == name), None)


def _shards(parts: Path) -> list[tuple[int, Path]]:
    if not parts.is_dir():
        return []
    found = [(int(m[1]), p) for p in parts.iterdir() if (m := _SHARD_RE.match(p.name))]
    return sorted(found)


def _chunk_at(data: bytes | mmap.mmap, q: int) -> bool:
    """Whether a well-formed chunk record header starts at ``q`` (lengths consistent)."""
    if q + 9 + 32 > len(data) or data[q] != Opcode.CHUNK:
        return False
    (length,) = struct.unpack_from("<Q", data, q + 1)
    (clen,) = struct.unpack_from("<I", data, q + 9 + 28)
    if clen > 4 or q + 9 + length > len(data) or q + 9 + 32 + clen + 8 > len(data):
        return False
    if bytes(data[q + 41 : q + 41 + clen]) not in (b"", b"zstd", b"lz4"):
        return False
    (rlen,) = struct.unpack_from("<Q", data, q + 41 + clen)
    return bool(length == 32 + clen + 8 + rlen)


def _resync(data: bytes | mmap.mmap, start: int) -> int | None:
    q = start
    while (q := data.find(bytes([Opcode.CHUNK]), q)) >= 0:
        if _chunk_at(data, q):
            return q
        q += 1
    return None


def _read_exact(cls: Any, body: bytes) -> Any:
    stream = ReadDataStream(BytesIO(body))
    rec = cls.read(stream)
    if stream.count != len(body):
        raise ValueError(f"{cls.__name__} record length mismatch")
    return rec


def _records(data: bytes | mmap.mmap, scan: _Scan) -> Iterator[Any]:
    """Top-level records of the data section; damaged stretches are reported and skipped."""
    pos, end_seen = len(MAGIC), False
    while pos < len(data):
        op = data[pos]
        ok_header = pos + 9 <= len(data)
        length = struct.unpack_from("<Q", data, pos + 1)[0] if ok_header else 0
        end = pos + 9 + length
        try:
            if not ok_header or end > len(data):
                raise EOFError
            body = bytes(data[pos + 9 : end])
            if op == Opcode.DATA_END:
                end_seen = True
                break
            if op == Opcode.CHUNK:
                chunk = _read_exact(Chunk, body)
                yield breakup_chunk(chunk, validate_crc=True)
            elif op == Opcode.SCHEMA:
                yield [_read_exact(Schema, body)]
            elif op == Opcode.CHANNEL:
                yield [_read_exact(Channel, body)]
            elif op == Opcode.METADATA:
                yield [_read_exact(Metadata, body)]
            elif op == Opcode.HEADER:
                yield [_read_exact(Header, body)]
            elif op == Opcode.MESSAGE:
                msg = Message.read(ReadDataStream(BytesIO(body)), length)
                yield [msg]
            elif op in _SKIP_OPCODES or op >= 0x80:
                pass
            else:
                raise ValueError(f"unexpected record opcode 0x{op:02x}")
            pos = end
        except Exception as exc:
            nxt = _resync(data, pos + 1)
            if nxt is None:
                what = "truncated" if isinstance(exc, EOFError) else f"unreadable ({exc})"
                scan.issues.append(f"{what} at byte {pos} of {len(data)}, nothing readable after")
                return
            scan.issues.append(f"damaged bytes {pos}..{nxt} skipped ({type(exc).__name__})")
            yield None  # tells the caller that the trial in progress is broken
            pos = nxt
    if not end_seen:
        scan.issues.append("unfinished file (no end of data)")
    elif len(data) < 8 + 29 or data[-8:] != MAGIC or data[-37] != Opcode.FOOTER:
        scan.issues.append("damaged summary or footer")


def _scan_file(path: Path, keep: frozenset[str]) -> _Scan:
    """Every complete trial of one file, with the raw messages of the ``keep`` topics."""
    scan = _Scan(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(len(MAGIC))
        if head != MAGIC:
            scan.is_mcap = False
            scan.issues.append(
                "empty file" if size == 0 else f"it starts with {head!r}, not the MCAP magic"
            )
            return scan
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            _walk(data, scan, keep)
    return scan


def _walk(data: mmap.mmap, scan: _Scan, keep: frozenset[str]) -> None:
    channels: dict[int, tuple[str, str]] = {}  # id: topic, message encoding
    ours = True  # unless the header names another writer; a lost header still means ours
    pending: list[_Raw] = []
    for batch in _records(data, scan):
        if batch is None:
            pending = []
            continue
        for rec in batch:
            if isinstance(rec, Header):
                ours = rec.library.startswith("toolgrasp")
                scan.library = rec.library
            elif isinstance(rec, Channel):
                channels[rec.id] = (rec.topic, rec.message_encoding)
            elif isinstance(rec, Metadata):
                scan.metadata.append((rec.name, dict(rec.metadata)))
            elif isinstance(rec, Message):
                known = channels.get(rec.channel_id)
                topic = (
                    known[0] if known else _FALLBACK_TOPICS.get(rec.channel_id) if ours else None
                )
                encoding = known[1] if known else None
                if topic == "/trial":
                    try:
                        trial = json.loads(rec.data)
                        index = int(trial["index"])
                        if not isinstance(trial["trial_id"], str) or not trial["trial_id"]:
                            raise ValueError("no trial_id")
                    except (ValueError, KeyError, TypeError) as exc:
                        scan.issues.append(f"bad trial message at t={rec.log_time} ns ({exc})")
                        pending = []
                        continue
                    lo = index * NS_PER_TRIAL
                    mine = [m for m in pending if lo <= m.log_time < lo + NS_PER_TRIAL]
                    if "/trial" in keep:
                        mine.append(_Raw(topic, rec.log_time, rec.publish_time, rec.data, "json"))
                    scan.groups.append(_Group(trial, mine))
                    pending = []
                elif topic is not None and topic in keep:
                    enc = _encoding(encoding, rec.data)
                    pending.append(_Raw(topic, rec.log_time, rec.publish_time, rec.data, enc))


@dataclass
class _Collection:
    groups: list[_Group]
    problems: list[str]
    scans: list[_Scan]
    parts: list[Path]


def _collect(path: str | Path, keep: frozenset[str]) -> _Collection:
    """Final file plus shards, deduplicated by trial id (first complete copy wins), sorted."""
    path = Path(path)
    shards = [p for _, p in _shards(parts_dir(path))]
    if path.is_dir():
        raise DatasetError(f"{path}: is a directory, not an MCAP dataset file")
    if not path.exists() and not shards:
        raise DatasetError(
            f"{path}: no such dataset (and no unfinished collection in {path}.parts)"
        )
    scans = []
    if path.exists():
        main = _scan_file(path, keep)
        if not main.is_mcap:
            raise DatasetError(f"{path}: not an MCAP file ({main.issues[0]})")
        if main.library is not None and not main.library.startswith("toolgrasp"):
            raise DatasetError(
                f"{path}: not a toolgrasp dataset (an MCAP file written by "
                f"{main.library or 'an unnamed writer'!r}); it is left as it is"
            )
        scans.append(main)
    scans += [_scan_file(p, keep) for p in shards]
    problems: list[str] = []
    if shards:
        problems.append(
            f"{path}: collection unfinished ({len(shards)} shards in {parts_dir(path)}); "
            "run the same `toolgrasp collect` command again to finish it (it resumes, then merges)"
        )
    for s in scans:
        if (p := s.problem()) is not None:
            problems.append(p)
    seen: set[str] = set()
    groups = []
    for s in scans:
        for g in s.groups:
            if g.trial["trial_id"] not in seen:
                seen.add(g.trial["trial_id"])
                groups.append(g)
    groups.sort(
        key=lambda g: (str(g.trial.get("dataset", "")), g.trial["index"], g.trial["trial_id"])
    )
    return _Collection(groups, problems, scans, shards)


CHECKSUM_KEY = "metadata_sha256"
"""Key of the config metadata's own checksum: a damaged record is detected, not trusted."""


def _metadata_sha256(meta: dict[str, str]) -> str:
    body = {k: v for k, v in meta.items() if k != CHECKSUM_KEY}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def sealed(meta: dict[str, str]) -> dict[str, str]:
    """``meta`` with its checksum (``metadata_sha256``), as the config metadata is written."""
    return {
        **{k: v for k, v in meta.items() if k != CHECKSUM_KEY},
        CHECKSUM_KEY: _metadata_sha256(meta),
    }


def _config(col: _Collection) -> dict[str, str]:
    """The first intact config metadata of the final file and shards, without its checksum (a
    record whose checksum fails is reported in ``col.problems`` and skipped); empty if none."""
    for s in col.scans:
        for name, m in s.metadata:
            if name != CONFIG_METADATA:
                continue
            if CHECKSUM_KEY in m and m[CHECKSUM_KEY] != _metadata_sha256(m):
                col.problems.append(
                    f"{s.path}: config metadata record is damaged (checksum mismatch); ignored"
                )
                continue
            return {k: v for k, v in m.items() if k != CHECKSUM_KEY}
    if col.groups:
        col.problems.append(
            f"{col.scans[0].path if col.scans else 'dataset'}: no intact config metadata record "
            "(missing or damaged)"
        )
    return {}


def _collection_info(col: _Collection) -> dict[str, str]:
    """When the collection ran: earliest start and latest end over all files, number of shards."""
    starts, ends, shards = [], [], set()
    for s in col.scans:
        for name, d in s.metadata:
            if name == SHARD_METADATA:
                shards.add((d.get("shard", ""), d.get("opened_at", "")))
            elif name == COLLECTION_METADATA:
                with contextlib.suppress(ValueError, TypeError):
                    shards.update((str(a), str(b)) for a, b in json.loads(d.get("shard_list", "")))
            if name in (COLLECTION_METADATA, SHARD_METADATA, SHARD_CLOSED_METADATA):
                if start := d.get("started_at") or d.get("opened_at"):
                    starts.append(start)
                if end := d.get("finished_at") or d.get("closed_at"):
                    ends.append(end)
    info = {"shards": str(len(shards)), "shard_list": json.dumps(sorted(shards))}
    if starts:
        info["started_at"] = min(starts)
    if ends:
        info["finished_at"] = max(ends)
    return info


def _clouds(g: _Group) -> dict[str, NDArray[np.float32]]:
    out: dict[str, NDArray[np.float32]] = {}
    for m in g.raw:
        if m.topic.startswith("/cloud/") and m.topic not in out:
            out[m.topic] = decode_cloud(m.data, m.encoding)
    return out


def _to_record(g: _Group, with_clouds: bool) -> TrialRecord:
    clouds = _clouds(g) if with_clouds else {}
    return TrialRecord.from_json_dict(
        g.trial, cloud=clouds.get("/cloud/before"), cloud_after=clouds.get("/cloud/after")
    )


def read_records(
    path: str | Path, *, with_clouds: bool = False, before_clouds: bool = False
) -> ReadResult:
    """Every stored trial of a dataset, salvaging unfinished or damaged files.

    Reads ``path`` and, when a collection is unfinished, the shards in ``<path>.parts`` too (and
    says so in ``problems``). Raises :class:`DatasetError` when there is nothing to read or
    ``path`` is not MCAP. ``with_clouds``: each record carries its clouds. ``before_clouds``:
    the records do not, and ``ReadResult.before_clouds`` holds the before clouds by trial id
    (what grading predicted states needs, in the same read of the file as the records: reading
    the file again for :func:`load_clouds` took as long as the first read, and decoded the after
    clouds too).
    """
    if with_clouds:
        keep = frozenset({"/cloud/before", "/cloud/after"})
    else:
        keep = frozenset({"/cloud/before"}) if before_clouds else frozenset()
    col = _collect(path, keep)
    res = ReadResult([], col.problems, _config(col), _collection_info(col))
    for g in col.groups:
        tid = g.trial["trial_id"]
        if before_clouds and not with_clouds:
            cloud = _clouds(g).get("/cloud/before")
            if cloud is not None:
                res.before_clouds[tid] = cloud
        try:
            res.records.append(_to_record(g, with_clouds))
            res.point_counts[tid] = (int(g.trial["n_points"]), int(g.trial["n_points_after"]))
        except (TypeError, ValueError, KeyError) as exc:
            res.problems.append(f"{path}: trial {tid} unreadable ({exc}); skipped")
    return res


def completed_ids(path: str | Path) -> set[str]:
    """Trial ids already safely stored for ``path`` (final file and shards); empty if none."""
    path = Path(path)
    if not path.exists() and not _shards(parts_dir(path)):
        return set()
    return {g.trial["trial_id"] for g in _collect(path, frozenset()).groups}


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``toolgrasp.config`` metadata of a dataset (final file, else the first shard)."""
    return _config(_collect(path, frozenset()))


def load_clouds(
    path: str | Path, trial_ids: Iterable[str] | None = None
) -> dict[str, tuple[NDArray[np.float32] | None, NDArray[np.float32] | None]]:
    """Before/after clouds, ``(N, 3)`` float32 in the shelf frame, by trial id (all if ``None``)."""
    wanted = None if trial_ids is None else set(trial_ids)
    col = _collect(path, frozenset({"/cloud/before", "/cloud/after"}))
    out: dict[str, tuple[NDArray[np.float32] | None, NDArray[np.float32] | None]] = {}
    for g in col.groups:
        tid = g.trial["trial_id"]
        if wanted is None or tid in wanted:
            clouds = _clouds(g)
            out[tid] = (clouds.get("/cloud/before"), clouds.get("/cloud/after"))
    return out


def _closed_count(shard: Path) -> int | None:
    """The trial count a closed shard's writer recorded (from the MCAP summary), if readable."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with shard.open("rb") as f:
            for m in make_reader(f).iter_metadata():
                if m.name == SHARD_CLOSED_METADATA:
                    return int(m.metadata["trials"])
    except (McapError, OSError, KeyError, ValueError, struct.error):
        return None
    return None


def finalize(path: str | Path) -> int:
    """Merge the final file and all shards into ``path`` atomically; returns the trial count.

    Safe to re-run after a kill at any moment: ``<path>.tmp`` is rewritten from scratch, the
    rename is atomic, and the shards are deleted only after it, so every trial ends up exactly
    once. Refuses (``DatasetError``) to merge shards whose ``config_digest`` metadata differ.
    """
    path = Path(path)
    parts = parts_dir(path)
    if not _shards(parts):
        if not path.exists():
            raise DatasetError(f"{path}: nothing to finalize (no file and no shards)")
        shutil.rmtree(parts, ignore_errors=True)
        return len(_collect(path, frozenset()).groups)
    shards = _shards(parts)
    if not path.exists() and len(shards) == 1 and shards[0][1].suffix == ".mcap":
        # One shard, closed (finished, then renamed from .tmp): it is the dataset as it stands,
        # so it is renamed, not rewritten (a fresh collection's usual case).
        shard = shards[0][1]
        count = _closed_count(shard)
        if count is not None:
            os.replace(shard, path)
            _fsync_dir(path.parent)
            shutil.rmtree(parts)
            return count
    col = _collect(path, frozenset(t for t, _ in _CHANNELS))
    digests = {
        m["config_digest"]
        for s in col.scans
        if (m := s.meta(CONFIG_METADATA)) and "config_digest" in m
    }
    if len(digests) > 1:
        raise DatasetError(
            f"{path}: shards were collected with different configs (digests {sorted(digests)}); "
            "collect them into separate datasets"
        )
    info = _collection_info(col)
    info.update(finalized_at=_now(), trials=str(len(col.groups)))
    tmp = Path(f"{path}.tmp")
    tmp.unlink(missing_ok=True)  # a merge killed earlier: its space counts as free
    # The merged file is about as large as its inputs, which stay until it is complete.
    needed = sum(p.stat().st_size for p in [path, *col.parts] if p.exists()) + 2**20
    free = _free_bytes(path.parent)
    if free < needed:
        raise DatasetWriteError(
            f"{path}: merging the {len(col.groups)} trials needs about {needed / 1e6:.1f} MB "
            f"free in {path.parent}, {free / 1e6:.1f} MB are; the trials are kept in {parts}: "
            "free space and run the same command again",
            errno.ENOSPC,
        )
    try:
        out = _McapOut(tmp, overwrite=True)
        try:
            out.metadata(CONFIG_METADATA, sealed(_config(col)))
            out.metadata(COLLECTION_METADATA, info)
            for g in col.groups:
                for raw in g.raw:
                    data = raw.data
                    if raw.encoding == "json" and raw.topic in _TOPIC_TYPES:  # written before
                        data = json_to_protobuf(_TOPIC_TYPES[raw.topic], data)
                    out.add(raw.topic, raw.log_time, data, raw.publish_time)
                out.flush()
            out.finish()
        except BaseException:
            out.abandon()
            raise
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise DatasetWriteError(
            f"{path}: cannot write the merged file ({exc.strerror or exc}); the trials are kept "
            f"in {parts}: free space and run the same command again",
            exc.errno,
        ) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    _fsync_dir(path.parent)
    shutil.rmtree(parts)
    return len(col.groups)
