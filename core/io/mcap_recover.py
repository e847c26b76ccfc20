"""A complete, indexed MCAP rebuilt from a truncated one (`hasten recover`, tools/cli/recover.py).

A recorder killed mid-write (or stopped by a full disk) leaves magic, header, then complete chunks
and records, perhaps a last record cut in the middle, and no DataEnd, summary or footer: the
seeking reader (`mcap.reader.make_reader`) refuses such a file. `recover` reads it with the
streaming reader, record by record, until the first record that is incomplete or unreadable, and
writes every schema, channel, message (same log_time, publish_time, sequence and bytes), metadata
and attachment read into a new file with a summary, indexes and footer.

One file at a time: a recording of several parts (`session.mcap`, `session.1.mcap`, ...; see
core/io/mcap.py) is recovered part by part. The input is never written to.

Outcome, as the official `mcap recover` reports it by exit code (`RecoverReport.exit_code`):
- 0: nothing was lost: the input was complete (it had its footer), or it ended on a record
  boundary (a writer killed after a flush), or it was cut within its summary (after DataEnd:
  the summary is rebuilt);
- 3: lossy: the input was cut in the middle of a record of its data section (the bytes of that
  record, typically the chunk being written, are dropped), or a chunk was corrupt;
- `NotRecoverable` (exit 1): not an MCAP file, or cut before the end of its header.
"""

from __future__ import annotations

import os
import stat
import struct
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer

from core.io.mcap import MCAP_MAGIC

LIBRARY = "hasten-recover/0.1"
CHUNK_SIZE = 1024 * 1024
# What a record that cannot be parsed raises in mcap 1.6 (a short read shows up as one of these).
READ_ERRORS = (McapError, EOFError, ValueError, struct.error, OverflowError, IndexError, KeyError)
MAGIC = MCAP_MAGIC
EXIT_OK = 0
EXIT_NOTHING = 1
EXIT_LOSSY = 3


class NotRecoverable(ValueError):
    """Nothing can be recovered from the input: not MCAP, or cut before the end of its header."""


def default_output(src: str | Path) -> Path:
    """`FILE.mcap` -> `FILE.recovered.mcap` beside it (any other name: `NAME.recovered.mcap`)."""
    src = Path(src)
    stem = src.stem if src.suffix == ".mcap" else src.name
    return src.with_name(f"{stem}.recovered.mcap")


@dataclass
class RecoverReport:
    input: str
    output: str
    footer: bool = False  # the input was finished (it has its footer)
    truncated_mid_record: bool = False  # the read stopped inside a record (its bytes are dropped)
    cut_in_summary: bool = False  # ... after DataEnd: every message was there
    input_bytes: int = 0
    recovered_bytes: int = 0  # the input up to the end of its last complete record
    messages_per_topic: dict[str, int] = field(default_factory=dict)
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    chunks: int = 0  # the input's chunks that were read whole
    corrupt_chunks: int = 0  # complete chunks whose data failed to decompress or to check (skipped)
    orphan_messages: int = 0  # messages of a channel the input never defined (not copied)
    stopped_at: str | None = None  # what ended the read before a footer, if anything did

    @property
    def dropped_bytes(self) -> int:
        return self.input_bytes - self.recovered_bytes

    @property
    def messages(self) -> int:
        return sum(self.messages_per_topic.values())

    @property
    def lossy(self) -> bool:
        return (self.truncated_mid_record and not self.cut_in_summary) or self.corrupt_chunks > 0

    @property
    def status(self) -> str:
        if self.lossy:
            return "lossy"
        return "complete" if self.footer else "recovered"

    @property
    def exit_code(self) -> int:
        return EXIT_LOSSY if self.lossy else EXIT_OK

    def to_dict(self) -> dict:
        out = asdict(self)
        out.update(
            status=self.status,
            exit_code=self.exit_code,
            messages=self.messages,
            dropped_bytes=self.dropped_bytes,
        )
        return out


class _Copy:
    """The records read, into a new Writer: ids remapped (a Writer numbers schemas and channels
    1, 2, ... itself, which keeps the ids of a file written by mcap's Python writer), duplicates
    (a channel repeated per chunk, or in the summary) written once."""

    def __init__(self, writer: Writer, report: RecoverReport) -> None:
        self.writer = writer
        self.report = report
        self.schemas: dict[int, int] = {}
        self.channels: dict[int, tuple[int, str]] = {}  # input id -> (output id, topic)

    def take(self, record) -> None:
        w, r = self.writer, self.report
        if isinstance(record, Schema):
            if record.id not in self.schemas and record.id != 0:
                self.schemas[record.id] = w.register_schema(name=record.name, encoding=record.encoding, data=record.data)
                r.schemas += 1
        elif isinstance(record, Channel):
            if record.id not in self.channels:
                schema = self.schemas.get(record.schema_id, 0)
                cid = w.register_channel(
                    topic=record.topic,
                    message_encoding=record.message_encoding,
                    schema_id=schema,
                    metadata=dict(record.metadata),
                )
                self.channels[record.id] = (cid, record.topic)
                r.channels += 1
                r.messages_per_topic.setdefault(record.topic, 0)
        elif isinstance(record, Message):
            known = self.channels.get(record.channel_id)
            if known is None:  # a message of a channel never defined: nothing can read it
                r.orphan_messages += 1
                return
            cid, topic = known
            w.add_message(
                cid, log_time=record.log_time, data=record.data, publish_time=record.publish_time, sequence=record.sequence
            )
            r.messages_per_topic[topic] += 1
        elif isinstance(record, Metadata):
            w.flush()  # the messages before it stay before it
            w.add_metadata(record.name, dict(record.metadata))
            r.metadata += 1
        elif isinstance(record, Attachment):
            w.flush()
            w.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
            r.attachments += 1


def _check_magic(stream, src: Path) -> None:
    head = stream.read(len(MAGIC))
    stream.seek(0)
    if head != MAGIC:
        if not head:
            raise NotRecoverable(f"{src}: empty file: nothing to recover")
        if len(head) < len(MAGIC) and MAGIC.startswith(head):
            raise NotRecoverable(f"{src}: cut inside the MCAP magic ({len(head)} bytes): nothing to recover")
        raise NotRecoverable(f"{src}: not an MCAP file (it does not begin with the MCAP magic)")


def _has_attachments(stream) -> bool:
    """Whether the input holds an Attachment record: a walk over the record headers only."""
    size = os.fstat(stream.fileno()).st_size
    pos = len(MAGIC)
    try:
        while pos + 9 <= size:
            stream.seek(pos)
            opcode, length = struct.unpack("<BQ", stream.read(9))
            if opcode == Opcode.ATTACHMENT:
                return True
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                return False
            pos += 9 + length
        return False
    finally:
        stream.seek(0)


def _read_into(src_stream, copy: _Copy, report: RecoverReport) -> Header | None:
    """Every complete record of the input into `copy`, until its footer or the first record that
    is cut or unreadable. Returns the input's header (None if it has none)."""
    reader = StreamReader(src_stream, skip_magic=False, emit_chunks=True, record_size_limit=max(report.input_bytes, 1))
    records = reader.records
    report.recovered_bytes = len(MAGIC)  # checked already (_check_magic)
    header = None
    in_summary = False
    while True:
        try:
            record = next(records)
        except StopIteration:  # footer and closing magic read
            report.recovered_bytes = src_stream.tell()
            return header
        except READ_ERRORS as exc:
            report.truncated_mid_record = report.recovered_bytes < report.input_bytes
            report.cut_in_summary = in_summary
            if isinstance(exc, EndOfFile):
                where = "inside a record" if report.truncated_mid_record else "after a complete record"
                report.stopped_at = f"end of file {where} at byte {report.recovered_bytes}"
            else:
                report.stopped_at = f"{exc.__class__.__name__} at byte {report.recovered_bytes}: {exc}"[:300]
            return header
        end = src_stream.tell()  # the record has been read whole, padding included
        if header is None:
            if not isinstance(record, Header):
                raise NotRecoverable(f"its first record is a {type(record).__name__}, not a Header")
            header = record
            copy.writer.start(profile=record.profile, library=f"{LIBRARY} from {record.library}"[:256])
        elif isinstance(record, Chunk):
            try:
                inner = breakup_chunk(record, validate_crc=True)
            except Exception:  # noqa: BLE001 - a corrupt chunk (zstd/lz4 error, CRC): skipped, counted
                report.corrupt_chunks += 1
                inner = []
            else:
                report.chunks += 1
            for r in inner:
                copy.take(r)
        elif isinstance(record, DataEnd):
            in_summary = True  # what follows is the summary: rebuilt, never copied
        elif isinstance(record, Footer):
            report.footer = True
        elif not in_summary or isinstance(record, (Schema, Channel)):  # a channel without messages: in the summary only
            copy.take(record)
        report.recovered_bytes = end


def recover(src: str | Path, dst: str | Path, overwrite: bool = False) -> RecoverReport:
    """Read the MCAP at `src` as far as it is complete and write it, indexed and finished, to `dst`.

    Raises NotRecoverable (the message names `src`) if nothing can be read, FileExistsError if
    `dst` exists and not `overwrite`, ValueError if `dst` is `src`. The output is written to a
    temporary file beside `dst` and moved there once complete: a failure leaves nothing behind."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise FileNotFoundError(f"{src}: no such file")
    if dst.exists() and os.path.samefile(src, dst):
        raise ValueError(f"{dst}: is the input; recover never writes to its input")
    if dst.exists() and not overwrite:
        raise FileExistsError(f"{dst}: already exists (overwrite it with --force)")
    if not dst.parent.is_dir():
        raise FileNotFoundError(f"{dst.parent}: no such folder (for {dst.name})")
    report = RecoverReport(input=str(src), output=str(dst), input_bytes=src.stat().st_size)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".part", dir=dst.parent)
    tmp = Path(tmp_name)
    try:
        os.fchmod(fd, stat.S_IMODE(src.stat().st_mode))  # the input's permissions, not mkstemp's 0600
        with os.fdopen(fd, "wb") as fout, open(src, "rb") as fin:
            _check_magic(fin, src)
            # An ATTACHMENT index only where there are attachments: mcap 1.6 writes an empty group
            # for it otherwise, which doctors flag (actors/recorder.py leaves it out too).
            attachments = IndexType.ATTACHMENT if _has_attachments(fin) else IndexType(0)
            writer = Writer(
                fout,
                chunk_size=CHUNK_SIZE,
                compression=CompressionType.ZSTD,
                index_types=IndexType.CHUNK | IndexType.MESSAGE | IndexType.METADATA | attachments,
            )
            try:
                header = _read_into(fin, _Copy(writer, report), report)
            except NotRecoverable as exc:
                raise NotRecoverable(f"{src}: not an MCAP recording: {exc}") from None
            if header is None:
                why = report.stopped_at or "no records"
                raise NotRecoverable(f"{src}: cut before the end of its MCAP header ({why}): nothing to recover")
            writer.finish()
            fout.flush()
            os.fsync(fout.fileno())
        if overwrite:
            os.replace(tmp, dst)
        else:
            try:
                os.link(tmp, dst)  # never replaces a file that appeared meanwhile
            except FileExistsError:
                raise FileExistsError(f"{dst}: already exists (overwrite it with --force)") from None
            except OSError:  # a file system without hard links
                if dst.exists():
                    raise FileExistsError(f"{dst}: already exists (overwrite it with --force)") from None
                os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    return report
