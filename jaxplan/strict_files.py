"""Strict readers of the scanner formats: a PLY or PCD file whose data do not match its header is refused.

open3d does not check that an ASCII PLY/PCD file holds the rows its header declares, nor that a
binary one holds the bytes: a truncated scan would be read as points made of uninitialised memory
(coordinates near 1e34 mm). :func:`read_ply` reads PLY with :mod:`plyfile` and checks the data
against the header; :func:`check_pcd` checks a PCD file before open3d reads it. Every refusal is one
line naming the file and the line (ASCII) or the element row (binary).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import JaxplanError


def _read_header(p: Path, limit: int = 65536) -> bytes:
    try:
        with open(p, "rb") as fh:
            return fh.read(limit)
    except OSError as exc:
        raise JaxplanError(f"cannot read {p}: {exc.strerror or exc}") from None


def _ply_error(p: Path, header_lines: int, offsets: dict, ascii_: bool, exc) -> JaxplanError:
    """A one-line message for a plyfile parse error, naming the file and the line (ASCII) or row."""
    from plyfile import PlyElementParseError, PlyHeaderParseError

    if isinstance(exc, PlyHeaderParseError):
        where = f" (header line {exc.line})" if exc.line else ""
        return JaxplanError(f"{p.name}: not a valid PLY header{where}: {exc.message}")
    if isinstance(exc, PlyElementParseError):
        el = exc.element.name if exc.element is not None else "?"
        count = exc.element.count if exc.element is not None else 0
        row = exc.row if exc.row is not None else 0
        prop = f", property {exc.prop.name!r}" if exc.prop is not None else ""
        if exc.message == "early end-of-file":
            what = f"truncated: the header declares {count} {el} element(s) but the data end after {row}"
        else:
            what = f"{exc.message} in {el} {row}{prop}"
        if ascii_:
            return JaxplanError(f"{p.name}:{header_lines + offsets.get(el, 0) + row + 1}: {what}")
        return JaxplanError(f"{p.name}: {what} (binary data)")
    return JaxplanError(f"{p.name}: cannot read PLY file: {exc}")


def read_ply(p: Path):
    """Read a PLY file with :mod:`plyfile`, checking the data against the header.

    Refuses a file whose data end before the counts the header declares, whose
    rows hold too few or too many values, or that has data left after the last
    declared element (a wrong count), naming the file and the line (ASCII) or
    the element row.
    """
    from plyfile import PlyData, PlyParseError

    head = _read_header(p)
    if not head.startswith(b"ply"):
        raise JaxplanError(f"{p.name} is not a PLY file (missing 'ply' magic)")
    end = head.find(b"end_header")
    if end < 0:
        raise JaxplanError(f"{p.name}: PLY header has no end_header")
    header_lines = head[:end].count(b"\n") + 1
    ascii_ = b"format ascii" in head[:end]
    offsets, total = {}, 0
    for m in re.finditer(rb"^element\s+(\S+)\s+(\d+)", head[:end], flags=re.MULTILINE):
        offsets[m.group(1).decode("ascii", "replace")] = total
        total += int(m.group(2))
    try:
        with open(p, "rb") as fh:
            # binary elements without list properties are mapped in one piece (plyfile's row-by-row
            # reader makes a Python call per value: 0.1-0.3 s per 100,000 points) and copied out of
            # the map at once below; it checks their size against the header as the row reader does
            ply = PlyData.read(fh, mmap="c" if not ascii_ else False)
            rest = b"" if ascii_ else fh.read()  # (plyfile closes the stream of an ASCII file)
            for el in ply.elements:
                if isinstance(el.data, np.memmap):
                    el.data = np.array(el.data)
        if ascii_:
            with open(p, "rb") as fh:
                raw = fh.read()
            rest = raw[raw.find(b"\n", raw.find(b"end_header")) + 1:]
            data_rows = [ln for ln in rest.split(b"\n") if ln.strip()]
            rest = b"\n".join(data_rows[total:])
    except PlyParseError as exc:
        raise _ply_error(p, header_lines, offsets, ascii_, exc) from None
    except OSError as exc:
        raise JaxplanError(f"cannot read {p}: {exc.strerror or exc}") from None
    except (ValueError, TypeError, IndexError, UnicodeDecodeError) as exc:
        raise JaxplanError(f"{p.name}: cannot read PLY file: {exc}") from None
    if ascii_:
        extra = [ln for ln in rest.split(b"\n") if ln.strip()]
        if extra:
            raise JaxplanError(f"{p.name}:{header_lines + total + 1}: {len(extra)} data line(s) after the "
                               f"{total} element(s) the header declares (a wrong count?)")
    elif rest.strip(b"\r\n\x00"):
        raise JaxplanError(f"{p.name}: {len(rest)} byte(s) of data after the {total} element(s) the header "
                           "declares (a wrong count or property type?)")
    return ply


_PCD_SIZES = (1, 2, 4, 8)


def check_pcd(p: Path) -> None:
    """Check a PCD file's header against its data before open3d reads it.

    open3d does not check that an ASCII file holds POINTS rows, nor that a
    binary one holds POINTS * row-size bytes; a truncated file would be read
    with made-up points. Refused, naming the file and the line: a header with
    missing or inconsistent FIELDS/SIZE/TYPE/COUNT/WIDTH/HEIGHT/POINTS/DATA,
    fewer or more data rows (bytes) than POINTS, a row with the wrong number
    of values.
    """
    try:
        with open(p, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise JaxplanError(f"cannot read {p}: {exc.strerror or exc}") from None
    h = _pcd_header(p, raw)
    _check_pcd_data(p, raw[h.pos:], h)


@dataclass(frozen=True)
class _PcdHeader:
    """A PCD header as far as the data check needs it: where the data start, the line numbers."""

    pos: int
    lineno: int
    data_kind: str
    fields: list
    sizes: list
    counts: list
    n_points: int
    header: dict


def _pcd_header(p: Path, raw: bytes) -> _PcdHeader:
    """Parse and check the header lines up to DATA (one-line errors naming file and line)."""
    pos, lineno, header = 0, 0, {}
    data_kind = None
    while pos < len(raw) and data_kind is None:
        nl = raw.find(b"\n", pos)
        nl = len(raw) if nl < 0 else nl
        line = raw[pos:nl].split(b"#", 1)[0].strip()
        lineno += 1
        pos = nl + 1
        if not line:
            continue
        try:
            key, *vals = line.decode("ascii").split()
        except UnicodeDecodeError:
            raise JaxplanError(f"{p.name}:{lineno}: not a PCD header line (binary bytes before DATA)") from None
        key = key.upper()
        if not header and key not in ("VERSION", "FIELDS"):
            raise JaxplanError(f"{p.name} is not a PCD file (no VERSION/FIELDS header)")
        header[key] = (vals, lineno)
        if key == "DATA":
            data_kind = (vals[0].lower() if vals else "")
    if data_kind is None:
        raise JaxplanError(f"{p.name}: PCD header has no DATA line")
    for key in ("FIELDS", "SIZE", "TYPE", "POINTS"):
        if key not in header:
            raise JaxplanError(f"{p.name}: PCD header has no {key} line")
    fields = header["FIELDS"][0]
    ln = header["SIZE"][1]
    try:
        sizes = [int(v) for v in header["SIZE"][0]]
        counts = [int(v) for v in header.get("COUNT", (["1"] * len(fields), 0))[0]]
        n_points = int(header["POINTS"][0][0])
        width = int(header["WIDTH"][0][0]) if "WIDTH" in header else n_points
        height = int(header["HEIGHT"][0][0]) if "HEIGHT" in header else 1
    except (ValueError, IndexError):
        raise JaxplanError(f"{p.name}: PCD header has a non-integer SIZE/COUNT/WIDTH/HEIGHT/POINTS") from None
    types = [t.upper() for t in header["TYPE"][0]]
    for key, vals in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(vals) != len(fields):
            raise JaxplanError(f"{p.name}: PCD header lists {len(fields)} FIELDS but {len(vals)} {key} value(s)")
    if any(s not in _PCD_SIZES for s in sizes) or any(t not in ("F", "U", "I") for t in types) \
            or any(c < 1 for c in counts):
        raise JaxplanError(f"{p.name}:{ln}: PCD SIZE must be 1/2/4/8, TYPE F/U/I and COUNT >= 1")
    if n_points < 0 or width * height != n_points:
        raise JaxplanError(f"{p.name}:{header['POINTS'][1]}: POINTS {n_points} is not WIDTH x HEIGHT "
                           f"({width} x {height})")
    return _PcdHeader(pos, lineno, data_kind, fields, sizes, counts, n_points, header)


def _check_pcd_data(p: Path, data: bytes, h: _PcdHeader) -> None:
    """The data after the header hold exactly ``POINTS`` rows (ASCII) or bytes (binary, compressed)."""
    lineno, data_kind, fields, n_points, header = h.lineno, h.data_kind, h.fields, h.n_points, h.header
    row = sum(s * c for s, c in zip(h.sizes, h.counts))
    ncol = sum(h.counts)
    if data_kind == "ascii":
        lines = data.split(b"\n")
        rows = [i for i, t in enumerate(lines) if t.strip()]
        if len(rows) != n_points:
            first = lineno + (rows[-1] + 2 if rows else 1)
            raise JaxplanError(f"{p.name}:{first}: POINTS {n_points} in the header but the file holds "
                               f"{len(rows)} data row(s)")
        if len(data.split()) != n_points * ncol:
            for i in rows:
                if len(lines[i].split()) != ncol:
                    raise JaxplanError(f"{p.name}:{lineno + i + 1}: expected {ncol} values "
                                       f"({' '.join(fields)}), got {len(lines[i].split())}")
    elif data_kind == "binary":
        need = n_points * row
        if len(data) < need:
            raise JaxplanError(f"{p.name}: truncated PCD: POINTS {n_points} needs {need} data bytes, the file "
                               f"holds {len(data)} ({len(data) // max(row, 1)} complete point(s))")
        if len(data) > need and data[need:].strip(b"\r\n\x00"):
            raise JaxplanError(f"{p.name}: {len(data) - need} byte(s) after the {n_points} points the header "
                               "declares (a wrong POINTS, SIZE or COUNT?)")
    elif data_kind == "binary_compressed":
        if len(data) < 8:
            raise JaxplanError(f"{p.name}: truncated PCD: no compressed data after the header")
        csize, usize = np.frombuffer(data[:8], dtype="<u4")
        if int(usize) != n_points * row:
            raise JaxplanError(f"{p.name}: compressed PCD holds {int(usize)} bytes uncompressed, the header "
                               f"declares {n_points} points of {row} bytes")
        if len(data) - 8 < int(csize):
            raise JaxplanError(f"{p.name}: truncated PCD: {len(data) - 8} of {int(csize)} compressed bytes")
    else:
        raise JaxplanError(f"{p.name}:{header['DATA'][1]}: unknown PCD DATA {data_kind!r} "
                           "(ascii, binary or binary_compressed)")
