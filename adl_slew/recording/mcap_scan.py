"""A record-by-record reader of MCAP files that goes on past damage (no ROS needed).

mcap's own readers stop at the first bad record (or trust a summary index that may itself be
damaged). :func:`scan_records` follows the chain of records of the data section from the
magic on, checks each chunk (decompression, CRC, the records inside) and, where a record is
bad or its length leads nowhere, skips it and resynchronises on the next chunk that checks
out. What it skipped is reported as :class:`Damage`, so that a recovery keeps every readable
message around a corrupt chunk and says what it left out.
"""
from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass
from io import BytesIO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (Attachment, Channel, Chunk, DataEnd, Footer, Message, Metadata,
                          Schema)

MAGIC = b'\x89MCAP0\r\n'
_HEADER = struct.Struct('<BQ')
_OPCODES = {int(op) for op in Opcode}
_READERS = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
            Opcode.METADATA: Metadata.read, Opcode.ATTACHMENT: Attachment.read,
            Opcode.CHUNK: Chunk.read, Opcode.DATA_END: DataEnd.read,
            Opcode.FOOTER: Footer.read}
#: A chunk candidate when resynchronising: the chunk opcode and a length below 4 GiB.
_CHUNK_START = re.compile(re.escape(bytes([Opcode.CHUNK])) + rb'.{4}\x00\x00\x00\x00', re.S)
#: Largest chunk this reader decompresses [bytes]; a larger declared size is damage.
MAX_CHUNK_BYTES = 1 << 30
# What parsing damaged bytes raises (mcap's own errors, short reads, bad text, bad numbers).
_PARSE_ERRORS = (McapError, struct.error, ValueError, EOFError, IndexError, KeyError,
                 OverflowError, MemoryError)
try:
    import zstandard
    _PARSE_ERRORS += (zstandard.ZstdError,)
except ImportError:  # pragma: no cover - mcap needs it for the files we write
    zstandard = None


@dataclass(frozen=True)
class Damage:
    """A part of a file that was skipped.

    Attributes
    ----------
    start_byte, end_byte : int
        Offsets of the skipped bytes (end exclusive).
    reason : str
        What was wrong there.
    """

    start_byte: int
    end_byte: int
    reason: str

    def __str__(self) -> str:
        return f'bytes {self.start_byte}..{self.end_byte}: {self.reason}'


def _name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f'unknown (opcode {opcode:#04x})'


def _parse(opcode: int, body: bytes):
    stream = ReadDataStream(BytesIO(body))
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, len(body))
    reader = _READERS.get(opcode)
    return None if reader is None else reader(stream)


def _chunk_records(chunk: Chunk) -> list:
    """The records inside a chunk; raises on any damage (size, compression, CRC, records)."""
    if chunk.uncompressed_size > MAX_CHUNK_BYTES:
        raise ValueError(f'declared uncompressed size {chunk.uncompressed_size} bytes')
    if chunk.compression == 'zstd':
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == '':
        data = chunk.data
    else:
        raise ValueError(f'compression {chunk.compression!r} not readable')
    if len(data) != chunk.uncompressed_size:
        raise ValueError(f'{len(data)} bytes after decompression, '
                         f'{chunk.uncompressed_size} declared')
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError('CRC check failed')
    records, pos = [], 0
    while pos < len(data):
        opcode, length = _HEADER.unpack_from(data, pos)
        body = data[pos + 9:pos + 9 + length]
        if len(body) != length:
            raise ValueError(f'record at chunk byte {pos} runs past the chunk')
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            records.append(_parse(opcode, body))
        pos += 9 + length
    return records


def _chunk_at(data: bytes, pos: int):
    """(chunk records, end) if a chunk that checks out starts at ``pos``, else None."""
    try:
        _, length = _HEADER.unpack_from(data, pos)
        body = data[pos + 9:pos + 9 + length]
        if len(body) != length:
            return None
        return _chunk_records(_parse(Opcode.CHUNK, body)), pos + 9 + length
    except _PARSE_ERRORS:
        return None


class RecordScan:
    """The records of an MCAP file's data section, in file order, past any damage.

    Attributes
    ----------
    damage : list of Damage
        The skipped parts with readable records after them, in file order (a torn end is
        in ``stopped_at``).
    data_end : bool
        Whether the end of the data section (``DataEnd`` or ``Footer``) was reached.
    stopped_at : str
        ``end of file``, or what ended the readable part at the end of a truncated file.
    """

    def __init__(self):
        self.damage: list = []
        self.data_end = False
        self.stopped_at = 'end of file'

    def records(self, data: bytes):
        """Yield the Schema, Channel, Message, Metadata and Attachment records of ``data``
        (the whole file, starting with the MCAP magic)."""
        pos = len(MAGIC)
        while pos < len(data):
            if len(data) - pos < _HEADER.size:
                self.stopped_at = (f'torn record header at byte {pos} '
                                   f'({len(data) - pos} of {_HEADER.size} bytes)')
                return
            opcode, length = _HEADER.unpack_from(data, pos)
            end = pos + _HEADER.size + length
            problem = None
            found: list = []
            if opcode not in _OPCODES:
                problem = f'no record starts here ({_name(opcode)})'
            elif end > len(data):
                problem = (f'{_name(opcode)} record of {length} bytes runs past the end of '
                           f'the file ({len(data) - pos - _HEADER.size} bytes left)')
            else:
                try:
                    record = _parse(opcode, data[pos + _HEADER.size:end])
                    found = (_chunk_records(record) if isinstance(record, Chunk)
                             else [] if record is None else [record])
                except _PARSE_ERRORS as exc:
                    problem = f'{_name(opcode)} record is damaged ({_error_text(exc)})'
            if problem is None:
                for record in found:
                    if isinstance(record, (DataEnd, Footer)):
                        self.data_end = True
                        self._check_data_crc(data, pos, record)
                        return
                    yield record
                pos = end
                continue
            after = self._resync(data, pos + 1)
            if after is None:
                # Nothing readable follows: the torn end of a truncated file, not a skip.
                self.stopped_at = f'{problem} at byte {pos}'
                return
            self.damage.append(Damage(pos, after, problem))
            pos = after

    def _check_data_crc(self, data: bytes, pos: int, record) -> None:
        # The records outside chunks (metadata, schemas, indexes) have no CRC of their own;
        # the data section's CRC (when written) covers them. Found damage explains a mismatch.
        crc = getattr(record, 'data_section_crc', 0)
        if crc and not self.damage and zlib.crc32(data[:pos]) != crc:
            self.damage.append(Damage(0, pos, 'data section CRC check failed: a record '
                                      'outside the chunks (metadata, schema, channel or '
                                      'index) is damaged'))

    @staticmethod
    def _resync(data: bytes, start: int) -> int | None:
        """Offset of the next chunk that checks out after ``start`` (None: none)."""
        for match in _CHUNK_START.finditer(data, start):
            if _chunk_at(data, match.start()) is not None:
                return match.start()
        return None


def _error_text(exc: Exception) -> str:
    return f'{type(exc).__name__}: {exc}' if str(exc) else type(exc).__name__
