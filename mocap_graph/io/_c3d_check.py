"""A pure-Python check of a C3D file's header and parameter section, run before ``ezc3d``.

``ezc3d`` is a C++ library: some corrupt files make it crash the interpreter (a description
length byte set to 0xFF in the parameter section is enough), read for seconds, or silently
return fewer frames than the header announces. :func:`check_c3d` walks the same structures
with every offset bounds-checked, so a malformed file becomes a
:class:`~mocap_graph.errors.FileFormatError` naming the byte offset and the field; what it
cannot rule out is reported in :attr:`C3DLayout.risks`, and the reader then runs ``ezc3d`` in a
child process.

The C3D layout (from the public format description, c3d.org)
------------------------------------------------------------
The file is a sequence of 512-byte blocks, numbered from 1.

- **Header** (block 1), 16-bit words: byte 0 = first block of the parameter section, byte 1 =
  0x50 (the C3D key); word 2 = number of 3D points; word 3 = analog measurements per 3D frame
  (channels x samples per frame); words 4, 5 = first and last frame (1-based); words 7-8 =
  scale factor (float; negative means the data are floats); word 9 = first block of the data;
  word 10 = analog samples per 3D frame; words 11-12 = the 3D frame rate (float).
- **Parameter section** (from block ``header byte 0``): a 4-byte header (byte 1 = 0x50 for
  ezc3d, byte 2 = number of 512-byte blocks, byte 3 = processor type: 84 Intel (little-endian,
  IEEE floats), 85 DEC (little-endian integers, VAX floats), 86 MIPS (big-endian)), then a
  chain of records. A record is: int8 name length (negative = locked; 0 ends the chain), int8
  group id (negative: a group; positive: a parameter of group ``|id|``), the name, an int16
  offset from the offset field itself to the next record (0: the last record). A group then
  has a 1-byte description length and the description; a parameter has an int8 type (-1 char,
  1 byte, 2 int16, 4 float), a byte count of dimensions, the dimensions (1 byte each), the
  data (``|type| x prod(dims)`` bytes), a description length and the description.
- **Data section** (from block ``POINT:DATA_START``): per frame, 4 values per point (x, y, z,
  residual/camera word) then the analog samples, each a float (4 bytes) if the scale factor is
  negative, else an int16. So a frame has ``(4 n_points + n_analog) x (4 or 2)`` bytes and the
  file must hold ``n_frames`` of them.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import FileFormatError

__all__ = ["C3DLayout", "check_c3d"]

BLOCK = 512
_PROCESSORS = {84: "Intel", 85: "DEC", 86: "MIPS"}
_TYPES = {-1: "char", 1: "byte", 2: "int16", 4: "float"}


@dataclass(frozen=True)
class C3DLayout:
    """What :func:`check_c3d` found. Frame counts: ``n_frames_expected`` from the header (or
    ``POINT:FRAMES`` past 65535 frames), ``n_frames_complete`` whole frames actually in the file.
    ``risks``: reasons ``ezc3d`` might still misbehave on the file (empty: none known)."""

    path: str
    processor: str
    n_points: int
    n_analog: int  #: analog measurements per 3D frame
    first_frame: int
    last_frame: int
    n_frames_expected: int
    n_frames_complete: int
    data_start: int  #: byte offset of the data section
    frame_bytes: int
    is_float: bool
    rate: float
    parameters: dict = field(repr=False)  #: {group: {parameter: decoded value}}
    offsets: dict = field(repr=False)  #: {"GROUP:PARAMETER": byte offset of its data in the file}
    risks: tuple[str, ...] = ()


class _Reader:
    """Bounds-checked little/big-endian decoding of ``buf`` with DEC float support."""

    def __init__(self, buf: bytes, path: str, processor: int) -> None:
        self.buf, self.path = buf, path
        self.end = "<" if processor in (84, 85) else ">"
        self.dec = processor == 85

    def need(self, pos: int, n: int, what: str, limit: int, limit_is: str) -> None:
        lim = limit
        if pos < 0 or pos + n > lim:
            where = limit_is
            raise FileFormatError(self.path, None, f"{what} ({n} bytes) runs past {where} (byte {lim})",
                                  at=f"byte {pos}")

    def i8(self, pos: int) -> int:
        return struct.unpack_from("b", self.buf, pos)[0]

    def u8(self, pos: int) -> int:
        return self.buf[pos]

    def i16(self, pos: int) -> int:
        return struct.unpack_from(self.end + "h", self.buf, pos)[0]

    def u16(self, pos: int) -> int:
        return struct.unpack_from(self.end + "H", self.buf, pos)[0]

    def f32(self, pos: int) -> float:
        if self.dec:
            b = self.buf[pos:pos + 4]
            # VAX F-float: the two 16-bit words are swapped relative to IEEE little-endian and
            # the exponent bias is larger by 2 (a factor 4).
            if b[1] == 0 and b[0] == 0 and b[3] == 0 and b[2] == 0:
                return 0.0
            return struct.unpack("<f", bytes((b[2], b[3], b[0], b[1])))[0] / 4.0
        return struct.unpack_from(self.end + "f", self.buf, pos)[0]


def _read_head(path: Path, max_bytes: int) -> tuple[bytes, int]:
    size = path.stat().st_size
    with open(path, "rb") as fh:
        return fh.read(min(size, max_bytes)), size


def check_c3d(path: str | Path) -> C3DLayout:
    """Validate the header and parameter section of the C3D file ``path`` (see the module
    docstring for the layout). Raises :class:`FileFormatError` naming the byte offset, the
    parameter and the expected and actual values. Reads only the header and parameters."""
    path = Path(path)
    p = str(path)
    if path.is_dir():
        raise FileFormatError(p, None, "is a directory, not a C3D file")
    if not path.is_file():
        raise FileFormatError(p, None, "is not a regular file (a device, socket or pipe?)")
    # header + at most 255 parameter blocks after the parameter pointer (<= 256 blocks)
    head, size = _read_head(path, BLOCK * 257)
    if size < BLOCK:
        raise FileFormatError(p, None, f"{size} bytes is shorter than a C3D header (512 bytes)")
    pblock, key = head[0], head[1]
    if key != 0x50:
        raise FileFormatError(p, None, f"the C3D key (byte 1) must be 0x50, got 0x{key:02X}; is this a C3D file?",
                              at="byte 1")
    if pblock < 2:
        raise FileFormatError(p, None, f"the parameter section must start at block 2 or later, byte 0 says {pblock}",
                              at="byte 0")
    P = BLOCK * (pblock - 1)
    if P + 4 > size:
        raise FileFormatError(p, None, f"the parameter section (block {pblock}, byte {P}) starts past the end "
                              f"of the file ({size} bytes)", at="byte 0")
    if P + BLOCK > len(head):  # the pointer can be up to 255 blocks; read what is there
        with open(path, "rb") as fh:
            head = fh.read(min(size, P + BLOCK * 256))
    ptype = head[P + 3]
    if ptype not in _PROCESSORS:
        raise FileFormatError(p, None, f"processor type must be 84 (Intel), 85 (DEC) or 86 (MIPS), got {ptype}",
                              at=f"byte {P + 3}")
    if head[P + 1] != 0x50 and not (head[P] == 0 and head[P + 1] == 0):
        raise FileFormatError(p, None, f"the parameter section's key must be 0x50, got 0x{head[P + 1]:02X}",
                              at=f"byte {P + 1}")
    nblocks = head[P + 2]
    if nblocks == 0:
        raise FileFormatError(p, None, "the parameter section has 0 blocks", at=f"byte {P + 2}")
    E = P + BLOCK * nblocks
    if E > size:
        raise FileFormatError(p, None, f"the parameter section has {nblocks} blocks (to byte {E}) but the file "
                              f"has {size} bytes", at=f"byte {P + 2}")
    r = _Reader(head, p, ptype)
    risks: list[str] = []

    # -- header words (1-based word w is at byte 2(w-1))
    n_points, n_analog = r.u16(2), r.u16(4)
    first, last = r.u16(6), r.u16(8)
    scale, data_block = r.f32(12), r.u16(16)
    rate_h = r.f32(20)

    # -- parameter records
    groups: dict[int, str] = {}
    params: list[tuple[int, str, int, object, int, int]] = []  # (gid, name, type, value, record, data)
    pos = P + 4
    while True:
        if pos + 2 > E:
            break  # the chain may end at the section's end without a terminating record
        nl, gid = r.i8(pos), r.i8(pos + 1)
        if nl == 0:
            break
        n = abs(nl)
        r.need(pos + 2, n + 2, "a parameter name and offset", E, "the end of the parameter section")
        name = head[pos + 2:pos + 2 + n].decode("latin-1").strip().upper()
        off_pos = pos + 2 + n
        offset = r.i16(off_pos)
        nxt = off_pos + offset if offset != 0 else None
        if nxt is not None and (offset < 2 or nxt > E):
            raise FileFormatError(p, None, f"record {name!r}: offset to the next record is {offset}, which "
                                  f"points {'backwards' if offset < 2 else 'past the parameter section'}",
                                  at=f"byte {off_pos}")
        limit = nxt if nxt is not None else E
        limit_is = "the next record" if nxt is not None else "the end of the parameter section"
        q = off_pos + 2
        if gid == 0:
            raise FileFormatError(p, None, f"record {name!r}: group id 0 is not valid", at=f"byte {pos + 1}")
        if gid < 0:
            r.need(q, 1, f"group {name!r} description length", limit, limit_is)
            r.need(q + 1, r.u8(q), f"group {name!r} description", limit, limit_is)
            if -gid in groups:
                raise FileFormatError(p, None, f"group id {-gid} is used by both {groups[-gid]!r} and {name!r}",
                                      at=f"byte {pos + 1}")
            if name in groups.values():
                risks.append(f"group name {name!r} appears twice")
            groups[-gid] = name
        else:
            r.need(q, 2, f"parameter {name!r} type and dimensions", limit, limit_is)
            t, nd = r.i8(q), r.u8(q + 1)
            if t not in _TYPES:
                raise FileFormatError(p, None, f"parameter {name!r}: type must be -1, 1, 2 or 4, got {t}",
                                      at=f"byte {q}")
            if nd > 7:
                risks.append(f"parameter {name!r} has {nd} dimensions (the format allows 7)")
            r.need(q + 2, nd, f"parameter {name!r} dimensions", limit, limit_is)
            dims = [r.u8(q + 2 + i) for i in range(nd)]
            count = math.prod(dims) if nd else 1
            d0 = q + 2 + nd
            nbytes = abs(t) * count
            r.need(d0, nbytes, f"parameter {name!r} data ({_TYPES[t]} x {dims})", limit, limit_is)
            r.need(d0 + nbytes, 1, f"parameter {name!r} description length", limit, limit_is)
            dl = r.u8(d0 + nbytes)
            r.need(d0 + nbytes + 1, dl, f"parameter {name!r} description", limit, limit_is)
            if dl >= 128:
                risks.append(f"parameter {name!r} has a description of {dl} >= 128 bytes")
            value: object = None
            if t == 2:
                value = [r.i16(d0 + 2 * i) for i in range(count)]
            elif t == 4:
                value = [r.f32(d0 + 4 * i) for i in range(count)]
            elif t == 1:
                value = list(head[d0:d0 + count])
            else:
                w = dims[0] if nd else 1
                raw = head[d0:d0 + count].decode("latin-1")
                value = [raw[i:i + w].strip() for i in range(0, len(raw), w)] if w else []
            params.append((gid, name, t, value, pos, d0))
        if nxt is None:
            break
        pos = nxt

    tree: dict[str, dict[str, object]] = {g: {} for g in groups.values()}
    offsets: dict[str, int] = {}
    for gid, name, t, value, at, d0 in params:
        if gid not in groups:
            raise FileFormatError(p, None, f"parameter {name!r} belongs to group id {gid}, which is not defined "
                                  f"(groups: {sorted(groups.values())})", at=f"byte {at + 1}")
        tree[groups[gid]][name] = value
        offsets[f"{groups[gid]}:{name}"] = d0

    def scalar(group: str, name: str, unsigned: bool = False) -> float | None:
        v = tree.get(group, {}).get(name)
        if not isinstance(v, list) or not v or isinstance(v[0], str):
            return None
        x = v[0]
        if unsigned and isinstance(x, int) and x < 0:
            x += 65536  # int16 counts above 32767 are stored unsigned
        return float(x)

    if "POINT" not in tree:
        raise FileFormatError(p, None, f"no POINT group in the parameter section (groups: {sorted(tree)})",
                              at=f"byte {P + 4}")
    used = scalar("POINT", "USED", unsigned=True)
    if used is None:
        raise FileFormatError(p, None, "parameter POINT:USED is missing or not a number", at="parameter POINT:USED")
    if int(used) != n_points:
        raise FileFormatError(p, None, f"POINT:USED is {int(used)} but the header (word 2) says {n_points} points",
                              at="parameter POINT:USED")
    ds_param = scalar("POINT", "DATA_START", unsigned=True)
    if ds_param is not None and int(ds_param) != data_block:
        raise FileFormatError(p, None, f"POINT:DATA_START is block {int(ds_param)} but the header (word 9) says "
                              f"block {data_block}", at="parameter POINT:DATA_START")
    if data_block < pblock + nblocks:
        raise FileFormatError(p, None, f"the data start at block {data_block}, inside the parameter section "
                              f"(blocks {pblock}..{pblock + nblocks - 1})", at="byte 16")
    scale_p = scalar("POINT", "SCALE")
    if scale_p is not None and (scale_p < 0) != (scale < 0):
        raise FileFormatError(p, None, f"the header scale factor ({scale:g}) and POINT:SCALE ({scale_p:g}) disagree "
                              f"on whether the data are floats", at="parameter POINT:SCALE")
    is_float = scale < 0
    analog_used = scalar("ANALOG", "USED", unsigned=True)
    spf = r.u16(18)
    if analog_used is not None and spf and int(analog_used) * spf != n_analog:
        raise FileFormatError(p, None, f"ANALOG:USED ({int(analog_used)}) x samples per frame ({spf}) is "
                              f"{int(analog_used) * spf}, but the header (word 3) says {n_analog} analog "
                              f"measurements per frame", at="parameter ANALOG:USED")
    if n_analog and analog_used is None:
        risks.append("the header announces analog data but ANALOG:USED is missing")
    if first < 1 or last < first:
        raise FileFormatError(p, None, f"the header's frame range {first}..{last} is empty (words 4-5)",
                              at="byte 6")
    n_expected = last - first + 1
    frames_p = scalar("POINT", "FRAMES", unsigned=True)
    if frames_p is not None and int(frames_p) != n_expected:
        if last == 65535 and frames_p > n_expected:
            n_expected = int(frames_p)  # past 65535 frames the header saturates
        else:
            raise FileFormatError(p, None, f"POINT:FRAMES is {int(frames_p)} but the header's frame range "
                                  f"{first}..{last} holds {n_expected} frames", at="parameter POINT:FRAMES")
    rate = scalar("POINT", "RATE")
    rate = rate_h if rate is None else rate
    if not (math.isfinite(rate) and rate > 0):
        raise FileFormatError(p, None, f"the point rate must be a positive number, got {rate!r}",
                              at="parameter POINT:RATE")
    if not math.isclose(rate, rate_h, rel_tol=1e-6):
        risks.append(f"POINT:RATE {rate:g} differs from the header rate {rate_h:g}")
    labels = tree["POINT"].get("LABELS")
    if n_points and not (isinstance(labels, list) and labels and isinstance(labels[0], str)):
        raise FileFormatError(p, None, "POINT:LABELS is missing or not text", at="parameter POINT:LABELS")
    frame_bytes = (4 * n_points + n_analog) * (4 if is_float else 2)
    data_start = BLOCK * (data_block - 1)
    if frame_bytes == 0:
        n_complete = n_expected
    else:
        n_complete = max(0, (size - data_start) // frame_bytes)
    return C3DLayout(p, _PROCESSORS[ptype], n_points, n_analog, first, last, n_expected,
                     min(n_complete, n_expected), data_start, frame_bytes, is_float, float(rate), tree,
                     offsets, tuple(risks))
