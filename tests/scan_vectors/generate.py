#!/usr/bin/env python3
"""Writes the shared scan test vectors and their manifest (tests/scan_vectors/).

Both readers are held to these files: the Rust one by tests/scan_vectors.rs, the browser's
(web/src/scan.js) by web/test/scan_vectors.test.js. Every expected point is computed here from the
numbers this script writes (rounded to f32 by `struct`, decimal strings rounded exactly with
`fractions`), never taken from a reader's output. PCD `binary_compressed` files are compressed by
this script's own LZF compressor (greedy, and literal runs only), field after field without the
padding fields `_`, as PCL writes them.

    python3 tests/scan_vectors/generate.py      # rewrites the files and manifest.json

Expected values in the manifest are JSON numbers (the shortest decimal that rounds to the f32: a
reader's test takes the number's f64 rounded to f32) or the strings "NaN", "Infinity", "-Infinity". An error is a kind and a fragment of the message both readers give:

    kind       Rust (fidnet::Error)   JS (FidnetError.kind)
    format     Error::Format          'format'
    unusable   Error::UnusableScan    'unusable'
    limit      Error::Limit           'limit'

Every message must also start with (Rust: contain) the file's name.
"""

import json
import math
import os
import struct
from fractions import Fraction

HERE = os.path.dirname(os.path.abspath(__file__))

# The limits these vectors assume; both tests check them against their reader's constants
# (src/limits.rs, and the block generated from it in web/src/scan.js).
LIMITS = {"MAX_SCAN_BYTES": 256 << 20, "MAX_SCAN_POINTS": 4_000_000, "MAX_ABS_INTENSITY": 1e6}
LZF_MAX_RATIO = 88

VECTORS = []
FILES = {}


def f32(v):
    """v rounded to f32 (round half to even; past the largest f32, an infinity), as a Python float."""
    try:
        return struct.unpack("<f", struct.pack("<f", v))[0]
    except OverflowError:
        return math.copysign(math.inf, v)


def f32_of_decimal(text):
    """The f32 nearest to the decimal number `text` (ties to even), rounded once, exactly."""
    x = Fraction(text)
    if x == 0:
        return -0.0 if text.strip().startswith("-") else 0.0
    sign = -1.0 if x < 0 else 1.0
    x = abs(x)
    # Binary exponent e with 2^e <= x < 2^(e+1), clamped to the subnormal range.
    e = x.numerator.bit_length() - x.denominator.bit_length()
    if Fraction(2) ** e > x:
        e -= 1
    e = max(e, -126)
    ulp = Fraction(2) ** (e - 23)
    q, r = divmod(x, ulp)
    q = int(q)
    if r > ulp / 2 or (r == ulp / 2 and q % 2 == 1):
        q += 1
    v = q * ulp
    if v >= Fraction(2) ** 128:
        return sign * math.inf
    return sign * float(v)


def jnum(v):
    """An expected f32 value for the manifest: "NaN", "Infinity", "-Infinity", or the shortest decimal
    that rounds to that f32 (so a JSON parser an f64 ulp off, as serde_json's default, still gives the
    f32 when its f64 is rounded to f32)."""
    if math.isnan(v):
        return "NaN"
    if math.isinf(v):
        return "Infinity" if v > 0 else "-Infinity"
    assert f32(v) == v, v
    for digits in range(1, 18):
        d = float(f"{v:.{digits}g}")
        if f32(d) == v and math.copysign(1, d) == math.copysign(1, v):
            return d
    raise AssertionError(v)


def lzf_compress(data, literal_only=False):
    """LZF (liblzf's format): greedy matches of 3..264 bytes up to 8192 back, else literal runs."""
    out = bytearray()
    lit = bytearray()

    def flush():
        for k in range(0, len(lit), 32):
            chunk = lit[k : k + 32]
            out.append(len(chunk) - 1)
            out.extend(chunk)
        lit.clear()

    table = {}
    i, n = 0, len(data)
    while i < n:
        if not literal_only and i + 3 <= n:
            key = bytes(data[i : i + 3])
            j = table.get(key)
            table[key] = i
            if j is not None and 1 <= i - j <= 8192:
                length, most = 3, min(264, n - i)
                while length < most and data[j + length] == data[i + length]:
                    length += 1
                flush()
                d, l = i - j - 1, length - 2
                if l < 7:
                    out.append((l << 5) | (d >> 8))
                else:
                    out.append((7 << 5) | (d >> 8))
                    out.append(l - 7)
                out.append(d & 0xFF)
                i += length
                continue
        lit.append(data[i])
        i += 1
    flush()
    return bytes(out)


# --- scalar types -------------------------------------------------------------------------------

# PCD TYPE+SIZE -> struct code, float or not.
PCD = {
    "F4": ("f", True), "F8": ("d", True), "U1": ("B", False), "U2": ("H", False), "U4": ("I", False),
    "U8": ("Q", False), "I1": ("b", False), "I2": ("h", False), "I4": ("i", False), "I8": ("q", False),
}


def as_read(ty, v):
    """What a reader returns for value v of PCD type `ty` (TYPE+SIZE): the value as f32 (integers go
    through f64 first, as the readers convert them)."""
    if ty == "F4":
        return f32(v)
    return f32(float(v))


def pack(ty, v):
    return struct.pack("<" + PCD[ty][0], v)


def ascii_token(ty, v):
    if PCD[ty][1]:
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(f32(v) if ty == "F4" else float(v))
    return str(v)


# --- writers ------------------------------------------------------------------------------------

def pcd_file(fields, rows, data="binary", width=None, height=1, mode="greedy", extra_header="", sizes=None):
    """A PCD file. fields: [(name, 'F4'-style type, count)], rows: per point a list per field of
    `count` values. For binary_compressed, `sizes` overrides (compressed, uncompressed) and `mode` is
    'greedy' or 'literal' (or bytes: the LZF stream itself)."""
    n = len(rows)
    width = n if width is None else width
    head = [
        "# .PCD v0.7 - Point Cloud Data file format",
        "VERSION 0.7",
        "FIELDS " + " ".join(f[0] for f in fields),
        "SIZE " + " ".join(f[1][1] for f in fields),
        "TYPE " + " ".join(f[1][0] for f in fields),
        "COUNT " + " ".join(str(f[2]) for f in fields),
        f"WIDTH {width}",
        f"HEIGHT {height}",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {n}",
    ]
    header = ("\n".join(head) + "\n" + extra_header + f"DATA {data}\n").encode()
    if data == "ascii":
        lines = []
        for r in rows:
            lines.append(" ".join(ascii_token(f[1], v) for f, vals in zip(fields, r) for v in vals))
        return header + ("\n".join(lines) + "\n").encode()
    if data == "binary":
        return header + b"".join(pack(f[1], v) for r in rows for f, vals in zip(fields, r) for v in vals)
    # binary_compressed: each field's values for every point, field after field, without the padding
    # fields '_' (PCL's pcd_io.cpp writer and reader both skip them).
    raw = b"".join(pack(f[1], r[k][c]) for k, f in enumerate(fields) if f[0] != "_" for r in rows for c in range(f[2]))
    z = mode if isinstance(mode, bytes) else lzf_compress(raw, literal_only=(mode == "literal"))
    c, u = sizes if sizes else (len(z), len(raw))
    return header + struct.pack("<II", c, u) + z


def ply_file(props, rows, fmt="binary_little_endian", before="", after_header="", after_data=b""):
    """A PLY file with `element vertex` of props [(name, ply type, struct code)]."""
    head = ["ply", f"format {fmt} 1.0", "comment fidnet scan vectors"]
    head.append(before.rstrip("\n")) if before else None
    head.append(f"element vertex {len(rows)}")
    head += [f"property {t} {name}" for name, t, _ in props]
    header = ("\n".join(head) + "\n" + after_header + "end_header\n").encode()
    if fmt == "ascii":
        tok = lambda code, v: repr(f32(v)) if code == "f" else repr(float(v)) if code == "d" else str(v)
        body = "".join(" ".join(tok(code, v) for (_, _, code), v in zip(props, r)) + "\n" for r in rows)
        return header + body.encode() + after_data
    return header + b"".join(struct.pack("<" + code, v) for r in rows for (_, _, code), v in zip(props, r)) + after_data


# --- manifest helpers ---------------------------------------------------------------------------

def add(path, data, **expect):
    FILES[path] = data
    VECTORS.append({"file": path, **expect})


def ok(path, data, points, ring=None, what=""):
    e = {"what": what, "points": [[jnum(v) for v in p] for p in points]}
    if ring is not None:
        e["ring"] = ring
    add(path, data, **e)


def same(path, data, twin, what=""):
    add(path, data, what=what, same_as=twin)


def err(path, data, kind, message, what=""):
    add(path, data, what=what, error={"kind": kind, "message": message})


def expected_points(fields, rows):
    """x, y, z, intensity per point as read (intensity 0 without one; names as the readers take them)."""
    names = [f[0].lower() for f in fields]
    inten = next((n for n in ("intensity", "i", "remission", "reflectance") if n in names), None)
    out = []
    for r in rows:
        p = []
        for a in ("x", "y", "z"):
            k = names.index(a)
            p.append(as_read(fields[k][1], r[k][0]))
        if inten is None:
            p.append(0.0)
        else:
            k = names.index(inten)
            p.append(as_read(fields[k][1], r[k][0]))
        out.append(p)
    return out


def rings_of(fields, rows):
    names = [f[0].lower() for f in fields]
    if "ring" not in names:
        return None
    k = names.index("ring")
    return [int(r[k][0]) for r in rows]


def pcd_three(stem, fields, rows, what, width=None, height=1, extra_modes=True):
    """The cloud in ascii (with its expected points) and binary and binary_compressed (same points)."""
    base = f"pcd/{stem}.ascii.pcd"
    ok(base, pcd_file(fields, rows, "ascii", width, height), expected_points(fields, rows), rings_of(fields, rows), what + " (ascii)")
    same(f"pcd/{stem}.binary.pcd", pcd_file(fields, rows, "binary", width, height), base, what + " (binary)")
    same(f"pcd/{stem}.compressed.pcd", pcd_file(fields, rows, "binary_compressed", width, height), base, what + " (binary_compressed, greedy LZF)")
    if extra_modes:
        same(f"pcd/{stem}.compressed_literal.pcd", pcd_file(fields, rows, "binary_compressed", width, height, mode="literal"), base, what + " (binary_compressed, literal runs only)")


# --- the vectors --------------------------------------------------------------------------------

def kitti_and_nuscenes():
    pts = [(1.5, -2.25, 0.125, 0.5), (-0.0, 1e-45, 3.4028234663852886e38, 1e7), (math.nan, math.inf, -math.inf, math.nan)]
    raw = b"".join(struct.pack("<4f", *p) for p in pts)
    ok("kitti/basic.bin", raw, [[f32(v) for v in p] for p in pts], what="three points: -0, a subnormal, the largest f32, NaN and infinities, a large intensity")
    err("kitti/truncated.bin", raw + b"\0" * 5, "format", "size 53 bytes is not a multiple of 16 bytes", "5 bytes after the last point")
    err("kitti/empty.bin", b"", "unusable", "contains no points", "0 bytes")
    rings = [0, 31, 65535]
    rawn = b"".join(struct.pack("<5f", *p, r) for p, r in zip(pts, rings))
    ok("nuscenes/basic.pcd.bin", rawn, [[f32(v) for v in p] for p in pts], rings, "three points with rings 0, 31, 65535")
    err("nuscenes/truncated.pcd.bin", rawn[:-3], "format", "is not a multiple of 20 bytes", "3 bytes short")
    for name, r, msg in [("fraction", 1.5, "ring value 1.5 is not an integer in 0..=65535"), ("negative", -1.0, "ring value -1 is not an integer"),
                         ("too_big", 65536.0, "ring value 65536 is not an integer"), ("nan", math.nan, "ring value NaN is not an integer")]:
        err(f"nuscenes/ring_{name}.pcd.bin", rawn[:20] + struct.pack("<5f", 1, 2, 3, 4, r), "format", "point 1: " + msg, f"second point's ring is {r}")


def pcd_layouts():
    # Every scalar type as the intensity, x/y/z as F4 and F8.
    samples = {"F4": [0.1, -7.75, 3.4e38], "F8": [0.1, -1e300, 5e-324], "U1": [0, 7, 255], "I1": [-128, 0, 127],
               "U2": [0, 300, 65535], "I2": [-32768, 1, 32767], "U4": [0, 16777217, 4294967295],
               "I4": [-2147483648, -16777217, 2147483647], "U8": [0, 9007199254740993, 18446744073709551615],
               "I8": [-9223372036854775808, 123456789, 9223372036854775807]}
    for ty, vals in samples.items():
        fields = [("x", "F4", 1), ("y", "F8", 1), ("z", "F4", 1), ("intensity", ty, 1)]
        rows = [[[0.5 * k], [-1.0 / 3 - k], [100.0 + k], [v]] for k, v in enumerate(vals)]
        pcd_three(f"type_{ty}", fields, rows, f"intensity of type {ty}, y F8", extra_modes=(ty == "F4"))
    # Organized 4x3 cloud with NaN points (as PCL writes dense=false clouds).
    rows = []
    for h in range(3):
        for w in range(4):
            if (h + w) % 3 == 0:
                rows.append([[math.nan], [math.nan], [math.nan], [0.0]])
            else:
                rows.append([[w * 0.25], [h * -0.5], [1.0 + w + h], [float(10 * h + w)]])
    pcd_three("organized_nan", [("x", "F4", 1), ("y", "F4", 1), ("z", "F4", 1), ("intensity", "F4", 1)], rows,
              "organized 4×3 cloud with NaN points", width=4, height=3)
    # Padding fields and multi-count fields around the used ones; a ring and intensity.
    fields = [("_", "U1", 3), ("x", "F4", 1), ("normal", "F4", 3), ("y", "F4", 1), ("_", "U1", 1), ("z", "F8", 1),
              ("ring", "U2", 1), ("reflectance", "U1", 1), ("t", "U4", 2)]
    rows = []
    for k in range(40):
        rows.append([[k % 256, 1, 2], [k * 0.5 - 3], [0.0, 0.0, 1.0], [math.sin(k)], [9], [k / 7.0], [k % 32], [(k * 37) % 256], [k, 1000 + k]])
    pcd_three("padding_multicount_ring", fields, rows, "padding fields (_ SIZE 1 COUNT 3 and 1), normal COUNT 3, t COUNT 2, ring U2, reflectance U1")
    # Repetitive data (long back-references, overlapping runs) in a bigger cloud.
    rows = [[[float(k // 50)], [0.0], [-1.5], [float(k % 2)], [k // 128]] for k in range(2000)]
    pcd_three("repetitive_ring", [("x", "F4", 1), ("y", "F4", 1), ("z", "F4", 1), ("i", "F4", 1), ("ring", "U1", 1)], rows,
              "2000 points of few distinct values (long LZF back-references), intensity named 'i', ring U1")
    # Intensity names and case; no intensity at all.
    for name in ("Intensity", "remission"):
        f = [("x", "F4", 1), ("y", "F4", 1), ("z", "F4", 1), (name, "F4", 1)]
        pcd_three(f"name_{name.lower()}", f, [[[1.0], [2.0], [3.0], [4.0]]], f"intensity named '{name}'", extra_modes=False)
    f = [("rgb", "U4", 1), ("z", "F4", 1), ("y", "F4", 1), ("x", "F4", 1)]
    pcd_three("no_intensity", f, [[[7], [3.0], [2.0], [1.0]], [[8], [-6.5], [5.0], [4.0]]], "no intensity field (0), x y z after another field in reverse order", extra_modes=False)


HEAD = "FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\n"


def pcd_errors():
    t = lambda s: s.encode()
    err("pcd/err_no_data.pcd", t("VERSION 0.7\nFIELDS x y z\n"), "format", "no DATA line found")
    err("pcd/err_binary_truncated.pcd", t(HEAD + "POINTS 3\nDATA binary\n" + "x" * 40), "format", "truncated: 3 points × 16 bytes per point are declared, but only 40 bytes")
    err("pcd/err_points_vs_width.pcd", t(HEAD + "POINTS 2\nWIDTH 3\nDATA ascii\n"), "format", "POINTS 2 differs from WIDTH × HEIGHT = 3")
    err("pcd/err_ascii_values.pcd", t(HEAD + "POINTS 1\nDATA ascii\n1.00 2.00 3.00\n"), "format", "point 0: the data line has 3 values, expected 4")
    err("pcd/err_ascii_more.pcd", t(HEAD + "POINTS 1\nDATA ascii\n1 2 3 4\n5 6 7 8\n"), "format", "more than the 1 points declared")
    err("pcd/err_ascii_token.pcd", t(HEAD + "POINTS 1\nDATA ascii\n1 2 three 4\n"), "format", "point 0: 'three' is not a valid float32 value for 'z'")
    err("pcd/err_ascii_short.pcd", t(HEAD + "POINTS 3\nDATA ascii\n1 2 3 4\n5 6 7 8\n" + "\n" * 8), "format", "3 points are declared but the data holds 2",
        "2 of 3 lines, then blank lines (enough bytes for 3 records, so not refused by size first)")
    err("pcd/err_duplicate_x.pcd", t("FIELDS x y X z\nSIZE 4 4 4 4\nTYPE F F F F\nPOINTS 1\nDATA ascii\n1 2 3 4\n"), "format", "field 'x' appears more than once")
    err("pcd/err_integer_y.pcd", t("FIELDS x y z\nSIZE 4 4 4\nTYPE F I F\nPOINTS 1\nDATA ascii\n1 2 3\n"), "format", "field 'y' is int32; x, y and z must be 32- or 64-bit floats")
    err("pcd/err_unknown_type.pcd", t("FIELDS x y z\nSIZE 4 4 4\nTYPE F F X\nPOINTS 1\nDATA ascii\n1 2 3\n"), "format", "field 'z' has TYPE 'X'; TYPE must be F, U or I")
    err("pcd/err_bad_size.pcd", t("FIELDS x y z\nSIZE 4 4 2\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n"), "format", "field 'z' has TYPE F with SIZE 2")
    err("pcd/err_count_zero.pcd", t("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 0 1\nPOINTS 1\nDATA ascii\n1 2 3\n"), "format", "field 'y' has COUNT 0")
    err("pcd/err_x_count2.pcd", t("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 2 1 1\nPOINTS 1\nDATA ascii\n1 1 2 3\n"), "format", "field 'x' has 2 values per point; it must have 1")
    err("pcd/err_no_fields.pcd", t("SIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n"), "format", "the header has no FIELDS line")
    err("pcd/err_size_count.pcd", t("FIELDS x y z\nSIZE 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n"), "format", "SIZE has 2 values but FIELDS names 3 fields (x y z)")
    err("pcd/err_unknown_data.pcd", t(HEAD + "POINTS 1\nDATA binary_lz4\n"), "format", "DATA 'binary_lz4' is not a known PCD encoding")
    err("pcd/err_width_two.pcd", t(HEAD + "WIDTH 2 3\nDATA ascii\n"), "format", "WIDTH must have one value, found 'WIDTH 2 3'")
    err("pcd/err_size_word.pcd", t("FIELDS x y z\nSIZE 4 four 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n"), "format", "SIZE value 'four' is not a whole number")
    err("pcd/err_no_points.pcd", t(HEAD + "DATA ascii\n1 2 3 4\n"), "format", "the header has neither POINTS nor WIDTH")
    err("pcd/err_zero_points.pcd", t(HEAD + "POINTS 0\nDATA ascii\n"), "unusable", "contains no points")
    err("pcd/err_no_z.pcd", t("FIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 1\nDATA ascii\n1 2\n"), "format", "no field 'z' (found: x y); x, y and z are required")
    ring = "FIELDS x y z ring\nSIZE 4 4 4 2\nTYPE F F F U\nPOINTS 1\nDATA ascii\n1 2 3 "
    ok("pcd/ring_ascii.pcd", t(ring + "5\n"), [[1.0, 2.0, 3.0, 0.0]], [5], "a ring field, ascii")
    err("pcd/err_ring_ascii.pcd", t(ring + "70000\n"), "format", "point 0: ring value 70000 is not an integer in 0..=65535", "ring 70000 in a U2 field")
    fring = "FIELDS x y z ring\nSIZE 4 4 4 4\nTYPE F F F F\nPOINTS 2\nDATA binary\n"
    err("pcd/err_ring_fraction.pcd", t(fring) + struct.pack("<8f", 1, 2, 3, 0, 1, 2, 3, 2.5), "format", "point 1: ring value 2.5 is not an integer in 0..=65535", "an F4 ring of 2.5, binary")
    err("pcd/err_ring_big.pcd", t(fring) + struct.pack("<8f", 1, 2, 3, 70000, 1, 2, 3, 2), "format", "point 0: ring value 70000 is not an integer in 0..=65535", "an F4 ring of 70000, binary")
    # Numbers past 64 bits, and a WIDTH × HEIGHT that overflows.
    err("pcd/err_width_huge.pcd", t(HEAD + "WIDTH 18446744073709551616\nDATA binary\n"), "format", "WIDTH value '18446744073709551616' is not a whole number")
    err("pcd/err_width_height_overflow.pcd", t(HEAD + "WIDTH 4294967296\nHEIGHT 4294967296\nDATA binary\n"), "format", "WIDTH × HEIGHT overflows")
    err("pcd/err_row_overflow.pcd", t("FIELDS x y z _\nSIZE 4 4 4 8\nTYPE F F F U\nCOUNT 1 1 1 2305843009213693952\nPOINTS 1\nDATA binary\n"), "format", "the record size overflows")


def pcd_text_edges():
    """Where the readers once disagreed: each is the CLI's (Rust's) behaviour."""
    t = lambda s: s.encode()
    # A byte-order mark before FIELDS: the keyword is not FIELDS (the CLI, as PCL, does not skip it).
    err("pcd/err_bom_fields.pcd", b"\xef\xbb\xbf" + t(HEAD + "POINTS 1\nDATA ascii\n1 2 3 4\n"), "format", "the header has no FIELDS line", "a UTF-8 BOM before FIELDS")
    # Keywords are compared in ASCII: 'ﬁelds' (ligature) is not FIELDS, 'ſize' (long s) not SIZE.
    ok("pcd/ligature_keywords.pcd", t("FIELDS x y z\nSIZE 4 4 4\nſIZE 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n"), [[1.0, 2.0, 3.0, 0.0]],
       what="'ſIZE' (long s) is not SIZE, so the line after SIZE is ignored")
    err("pcd/err_ligature_fields.pcd", t("ﬁELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n"), "format", "the header has no FIELDS line", "'ﬁELDS' (ligature ﬁ) is not FIELDS")
    # A line holding only a vertical tab is not blank (ASCII whitespace is space, \t, \n, \f, \r).
    err("pcd/err_vt_line.pcd", t(HEAD + "POINTS 1\nDATA ascii\n\x0b\n1 2 3 4\n"), "format", "point 0: the data line has 1 values, expected 4", "a data line of one vertical tab")
    # A form feed is blank, so the line is skipped.
    ok("pcd/ff_line.pcd", t(HEAD + "POINTS 1\nDATA ascii\n\x0c\n1 2 3 4\n"), [[1.0, 2.0, 3.0, 4.0]], what="a data line of one form feed is blank")
    # A BOM at the start of a data line is part of the token.
    err("pcd/err_bom_token.pcd", t(HEAD + "POINTS 1\nDATA ascii\n") + b"\xef\xbb\xbf" + t("1 2 3 4\n"), "format", "is not a valid float32 value for 'x'", "a UTF-8 BOM before the first value")
    # Non-breaking space around a keyword line is trimmed (Unicode whitespace), NEL (U+0085) too.
    ok("pcd/nbsp_header.pcd", t("\u00a0FIELDS x y z\u0085\n" + "SIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n"), [[1.0, 2.0, 3.0, 0.0]],
       what="a header line inside a no-break space and NEL (Unicode whitespace, trimmed as the CLI trims)")
    # ASCII decimal tokens rounded to f32 once (not through f64): just above the tie between 1 and
    # 1 + 2^-23, and just below the f32 overflow threshold; others that round the same either way.
    toks = ["1.0000000596046447753906251", "340282356779733661637539395458142568447", "-1.00000005960464477539062499", "1e-46", "+.5e1", "7.", "-0", "INF", "-Infinity", "NaN"]
    lines = [f"{toks[k]} {toks[k + 1]} 0.25" for k in range(0, len(toks), 2)]
    pts = []
    for k in range(0, len(toks), 2):
        v = []
        for s in (toks[k], toks[k + 1], "0.25"):
            low = s.lower().lstrip("+-")
            if low in ("inf", "infinity"):
                v.append(-math.inf if s.startswith("-") else math.inf)
            elif low == "nan":
                v.append(math.nan)
            else:
                v.append(f32_of_decimal(s))
        pts.append(v + [0.0])
    ok("pcd/decimal_rounding.pcd", t(f"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS {len(pts)}\nDATA ascii\n" + "\n".join(lines) + "\n"), pts,
       what="f32 tokens rounded once from the decimal: ties just above/below, the overflow threshold, signs, inf/nan spellings")


def pcd_compressed_errors():
    fields = [("x", "F4", 1), ("y", "F4", 1), ("z", "F4", 1), ("intensity", "F4", 1)]
    rows = [[[1.0], [2.0], [3.0], [4.0]], [[1.0], [2.0], [3.0], [4.0]], [[5.0], [6.0], [7.0], [8.0]]]
    good = pcd_file(fields, rows, "binary_compressed")
    ok("pcd/compressed_small.pcd", good, expected_points(fields, rows), what="three points, binary_compressed")
    raw_len = 3 * 16
    head = good[: good.index(b"DATA binary_compressed\n") + len("DATA binary_compressed\n")]
    z = good[len(head) + 8 :]
    c = lambda stream, cs=None, us=raw_len: head + struct.pack("<II", len(stream) if cs is None else cs, us) + stream
    err("pcd/err_compressed_no_sizes.pcd", head + b"\x05\0\0", "format", "DATA binary_compressed: the data is truncated: it must start with the compressed and uncompressed sizes", "3 bytes after DATA")
    err("pcd/err_compressed_size_past_end.pcd", c(z, cs=len(z) + 1), "format", f"the header declares {len(z) + 1} compressed bytes, but only {len(z)} bytes follow the sizes", "compressed size one byte past the end")
    err("pcd/err_compressed_uncompressed_mismatch.pcd", c(z, us=raw_len + 4), "format", f"the header declares {raw_len + 4} uncompressed bytes, but 3 points × 16 bytes per point are 48", "uncompressed size 4 bytes more than the points")
    # 12 points (192 bytes) from 2 compressed bytes: more than LZF's 88-fold.
    head12 = head.replace(b"WIDTH 3\n", b"WIDTH 12\n").replace(b"POINTS 3\n", b"POINTS 12\n")
    assert head12.count(b" 12\n") == 2 and 12 * 16 > 2 * LZF_MAX_RATIO
    err("pcd/err_compressed_ratio.pcd", head12 + struct.pack("<II", 2, 12 * 16) + b"\x00\x01", "format",
        f"2 compressed bytes cannot hold the 192 uncompressed bytes declared (LZF expands at most {LZF_MAX_RATIO}-fold)", "2 bytes cannot decode to 192")
    # Hand-written LZF streams (16 bytes of literals, then a command):
    lit = bytes([15]) + bytes(range(16))
    err("pcd/err_lzf_before_start.pcd", c(lit + bytes([(1 << 5) | 0, 16]) + bytes([31]) + bytes(32)[:29]), "format",
        "back-reference before the start of the output at byte 17 (17 bytes back, 16 bytes written)", "a back-reference 17 bytes back after 16 bytes")
    err("pcd/err_lzf_overrun.pcd", c(lit + lit + bytes([31]) + bytes(32)), "format", "the LZF data overruns the declared uncompressed size of 48 bytes at byte 34", "a literal run past 48 bytes")
    err("pcd/err_lzf_overrun_backref.pcd", c(lit + bytes([(7 << 5), 30, 15])), "format", "overruns the declared uncompressed size of 48 bytes at byte 17", "a back-reference of 39 bytes past 48")
    err("pcd/err_lzf_short.pcd", c(lit + bytes([(7 << 5), 13, 15]) + bytes([0, 9])), "format", "the LZF data ends after 39 of the 48 declared uncompressed bytes", "the stream ends 9 bytes short")
    err("pcd/err_lzf_literal_truncated.pcd", c(lit + bytes([(7 << 5), 13, 15]) + bytes([9, 1, 2])), "format", "the LZF data is truncated: a literal run of 10 bytes at byte 20 runs past its end", "a literal run cut off")
    err("pcd/err_lzf_backref_truncated.pcd", c(lit + bytes([(7 << 5), 13])), "format", "the LZF data is truncated: a back-reference at byte 17 runs past its end", "a back-reference cut off")
    # The limits, from the declared sizes, before anything is allocated.
    n = LIMITS["MAX_SCAN_POINTS"] + 1
    hdr = f"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH {n}\nDATA binary_compressed\n".encode()
    err("pcd/err_compressed_too_many_points.pcd", hdr + struct.pack("<II", 4, 12 * n) + bytes(4), "limit", f"points in the scan: {n} exceeds the limit of {LIMITS['MAX_SCAN_POINTS']}",
        "4,000,001 points declared (48 MB uncompressed) in a 100-byte file")
    n, pad = 1_000_000, 300
    hdr = f"FIELDS x y z extra\nSIZE 4 4 4 1\nTYPE F F F U\nCOUNT 1 1 1 {pad}\nWIDTH {n}\nDATA binary_compressed\n".encode()
    err("pcd/err_compressed_too_big.pcd", hdr + struct.pack("<II", 4, (12 + pad) * n) + bytes(4), "limit",
        f"uncompressed PCD data: {(12 + pad) * n} bytes exceeds the limit of {LIMITS['MAX_SCAN_BYTES']} bytes", "312,000,000 uncompressed bytes declared")


def ply_vectors():
    props = [("x", "float", "f"), ("y", "float", "f"), ("z", "float", "f"), ("intensity", "float", "f")]
    rows = [(0.5, -1.25, 3.0, 7.0), (math.nan, 2.0, -0.0, 1e9), (1e-40, -3.5, 2.0, -1.0)]
    pts = [[f32(v) for v in r] for r in rows]
    ok("ply/basic.ascii.ply", ply_file(props, rows, "ascii"), pts, what="four float properties, ascii")
    same("ply/basic.binary.ply", ply_file(props, rows), "ply/basic.ascii.ply", "four float properties, binary_little_endian")
    props = [("x", "double", "d"), ("y", "double", "d"), ("z", "double", "d"), ("scalar_Intensity", "uchar", "B"), ("ring", "ushort", "H")]
    rows = [(0.1, -2.0, 100.0, 200, 3), (1e300, -1e-300, 0.3, 0, 65535)]
    pts = [[f32(r[0]), f32(r[1]), f32(r[2]), float(r[3])] for r in rows]
    head = lambda fmt: ("ply\nformat " + fmt + " 1.0\nelement camera 1\nproperty float k\nproperty int m\n" + f"element vertex {len(rows)}\n" +
                        "".join(f"property {t} {n}\n" for n, t, _ in props) + "element face 1\nproperty list uchar int v\nend_header\n").encode()
    body = "9.5 3\n" + "".join(f"{r[0]!r} {r[1]!r} {r[2]!r} {r[3]} {r[4]}\n" for r in rows) + "3 0 1 2\n"
    ok("ply/elements.ascii.ply", head("ascii") + body.encode(), pts, [3, 65535],
       "double coordinates, uchar scalar_Intensity, ushort ring, an element before the vertices and a face list after")
    body = struct.pack("<fi", 9.5, 3) + b"".join(struct.pack("<dddBH", *r) for r in rows) + b"\x03" + struct.pack("<3i", 0, 1, 2)
    same("ply/elements.binary.ply", head("binary_little_endian") + body, "ply/elements.ascii.ply", "the same, binary_little_endian")
    t = lambda s: s.encode()
    V = "element vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    err("ply/err_big_endian.ply", t("ply\nformat binary_big_endian 1.0\nend_header\n"), "format", "binary_big_endian is not supported")
    err("ply/err_magic.ply", t("PLY\n"), "format", "the first line is not 'ply'")
    err("ply/err_bom_magic.ply", b"\xef\xbb\xbf" + t("ply\nformat ascii 1.0\n" + V + "end_header\n1 2 3\n"), "format", "the first line is not 'ply'", "a UTF-8 BOM before 'ply'")
    ok("ply/magic_spaces.ply", t("ply \r\nformat ascii 1.0\n" + V + "end_header\n1 2 3\n"), [[1.0, 2.0, 3.0, 0.0]], what="'ply ' with CRLF")
    err("ply/err_nbsp_magic.ply", t("ply\u00a0\nformat ascii 1.0\n" + V + "end_header\n1 2 3\n"), "format", "the first line is not 'ply'", "'ply' then a no-break space (trimmed as ASCII only)")
    err("ply/err_no_z.ply", t("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n"), "format", "no property 'z' (found: x y)")
    err("ply/err_no_end.ply", t("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"), "format", "no end_header line")
    err("ply/err_truncated.ply", t("ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n") + b"x" * 12, "format", "truncated: 2 points × 12 bytes")
    err("ply/err_zero_vertices.ply", t("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n"), "unusable", "contains no points")
    err("ply/err_list_in_vertex.ply", t("ply\nformat ascii 1.0\n" + V + "property list uchar int idx\nend_header\n1 2 3 0\n"), "format", "element 'vertex' has list property 'idx'")
    err("ply/err_property_first.ply", t("ply\nformat ascii 1.0\nproperty float x\n" + V + "end_header\n"), "format", "header line 3 is malformed: 'property float x'")
    err("ply/err_unknown_type.ply", t("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty half z\nend_header\n1 2 3\n"), "format", "unknown PLY property type 'half'")
    err("ply/err_count_word.ply", t("ply\nformat ascii 1.0\nelement vertex many\nproperty float x\nend_header\n"), "format", "element 'vertex' count 'many' is not a whole number")
    err("ply/err_count_huge.ply", t("ply\nformat ascii 1.0\nelement vertex 18446744073709551616\nproperty float x\nend_header\n"), "format", "element 'vertex' count '18446744073709551616' is not a whole number")
    err("ply/err_no_format.ply", t("ply\n" + V + "end_header\n1 2 3\n"), "format", "the header has no format line")
    err("ply/err_no_vertex.ply", t("ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n"), "format", "no 'element vertex'")
    err("ply/err_skip_truncated.ply", t("ply\nformat binary_little_endian 1.0\nelement camera 3\nproperty float k\n" + V + "end_header\n") + bytes(8), "format", "it ends inside element 'camera' (3 records), before the vertices")
    err("ply/err_ring.ply", t("ply\nformat ascii 1.0\n" + V + "property float ring\nend_header\n1 2 3 -2\n"), "format", "point 0: ring value -2 is not an integer in 0..=65535")
    err("ply/err_vt_line.ply", t("ply\nformat ascii 1.0\n" + V + "end_header\n\x0b\n1 2 3\n"), "format", "point 0: the data line has 1 values, expected 3", "a data line of one vertical tab")


def main():
    kitti_and_nuscenes()
    pcd_layouts()
    pcd_errors()
    pcd_text_edges()
    pcd_compressed_errors()
    ply_vectors()
    for path, data in FILES.items():
        full = os.path.join(HERE, path)
        os.makedirs(os.path.dirname(full), exist_ok=True)
        with open(full, "wb") as f:
            f.write(data)
    manifest = {
        "about": "Scan test vectors for the Rust reader (tests/scan_vectors.rs) and the browser's (web/test/scan_vectors.test.js); written by generate.py, which computes every expected value itself.",
        "limits": LIMITS,
        "error_kinds": {"format": {"rust": "Error::Format", "js": "format"}, "unusable": {"rust": "Error::UnusableScan", "js": "unusable"},
                        "limit": {"rust": "Error::Limit", "js": "limit"}},
        "vectors": VECTORS,
    }
    with open(os.path.join(HERE, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1, ensure_ascii=False, allow_nan=False)
        f.write("\n")
    kinds = {}
    for v in VECTORS:
        k = v["file"].split("/")[0] + (" error" if "error" in v else " ok")
        kinds[k] = kinds.get(k, 0) + 1
    print(len(VECTORS), "vectors:", ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())))


if __name__ == "__main__":
    main()
