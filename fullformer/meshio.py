"""The toolkit's one mesh loader: OBJ, OFF, PLY, STL, GLB/GLTF -> a validated ``trimesh.Trimesh``.

Real ShapeNet files are messy (multi-group OBJ, missing ``.mtl``, polygons, duplicated vertices, broken
files). Everything that is wrong with a file raises :class:`MeshError`, whose message names the file and the
problem, so batch jobs can record it and go on.

OBJ is parsed by a strict, vectorised reader of our own (about as fast as trimesh's, but it detects
truncation, bad indices and non-numeric coordinates instead of silently dropping or mis-reading them, and
it keeps every group); it ignores materials, so a missing ``.mtl`` never matters. It reads UTF-8 with or
without a byte-order mark and any line ending (LF, CRLF, old Mac CR-only). Other formats go through
trimesh, with scenes merged into one mesh.

Before a file is read whole it is checked by what it holds (:func:`check_mesh_content`): a text format
(OBJ, OFF, ASCII PLY/STL, glTF) with NUL bytes is binary data, refused from its first and last 64 KiB or,
for NULs in between, while it is read in 1 MiB blocks (so a text file padded with gigabytes of zeros costs
milliseconds and no memory); a binary PLY/STL/GLB whose header declares more or fewer bytes than the file
has is truncated or padded; and a file whose parse would need more memory than is available
(:data:`PARSE_BYTES_PER_FILE_BYTE`) is refused before parsing.
"""
from __future__ import annotations

import re
import struct
import warnings
from pathlib import Path

import numpy as np
import trimesh

from .fileio import file_sha256  # noqa: F401  (re-exported for meshio.file_sha256 callers)
from .limits import available_memory_bytes, format_bytes

SUPPORTED_SUFFIXES = (".obj", ".off", ".ply", ".stl", ".glb", ".gltf")


class MeshError(Exception):
    """A mesh file cannot be used. ``path`` is the file, ``problem`` says what is wrong."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def load_mesh(path, merge_vertices: bool = True) -> trimesh.Trimesh:
    """Load and validate a mesh file.

    Returns a ``trimesh.Trimesh`` in the file's own coordinates (source units), all parts merged, duplicated
    vertices merged when ``merge_vertices``. ``mesh.metadata`` holds ``source_path`` and ``parts`` (number of
    OBJ objects/groups or scene geometries).

    Raises MeshError for: a missing path, a directory or pipe, an empty or unreadable file, binary data in a
    text format, a binary file whose size disagrees with its header, a file too large to parse in the
    available memory, a truncated or malformed file, NaN/inf coordinates, coordinates beyond
    :data:`MAX_ABS_COORD` (float overflow) or an extent below :data:`MIN_EXTENT` (float underflow),
    face/vt/vn indices out of range, faces before their vertices, no faces, zero total area.
    """
    path = Path(path)
    if not path.exists():
        raise MeshError(path, "no such file")
    if path.is_dir():
        raise MeshError(path, "is a directory, expected a mesh file")
    if not path.is_file():  # reading a FIFO would block forever
        raise MeshError(path, "not a regular file (a pipe, socket or device), expected a mesh file")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise MeshError(path, f"unsupported format {suffix!r} (supported: {', '.join(SUPPORTED_SUFFIXES)})")
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise MeshError(path, f"cannot stat file ({exc})") from exc
    if size == 0:
        raise MeshError(path, "empty file")

    is_text = check_mesh_content(path, suffix, size)
    if suffix == ".obj":
        vertices, faces, parts = _read_obj(path, size)
    else:
        if is_text:
            _scan_text(path, size, suffix[1:].upper())  # NULs between head and tail: refused before trimesh reads
        vertices, faces, parts = _read_with_trimesh(path, suffix)
    _validate_arrays(path, vertices, faces)

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    if merge_vertices:
        mesh.merge_vertices()
    area = float(mesh.area)
    if not np.isfinite(area) or area <= 0.0:
        raise MeshError(path, f"zero total surface area ({len(mesh.faces)} faces, all degenerate)")
    mesh.metadata["source_path"] = str(path)
    mesh.metadata["parts"] = int(parts)
    return mesh


def validate_mesh_file(path) -> None:
    """Raise :class:`MeshError` when ``path`` is not a mesh the toolkit can use; return None when it is.

    The one verdict every stage shares (curation's filter before scoring, prep before sampling): the same
    checks and the same message as :func:`load_mesh`, without merging vertices (merging changes no verdict).
    """
    load_mesh(path, merge_vertices=False)


# --- content checks before a file is read whole --------------------------------------------------------

# Peak memory of a parse per byte of file (measured on a 44 MB OBJ: 14x on the fast path, 36x on the strict
# general path; trimesh's readers are of the same order). A file needing more than the available memory is
# refused before parsing instead of dying mid-way.
PARSE_BYTES_PER_FILE_BYTE = 40
SNIFF_BYTES = 64 * 1024        # head and tail read before anything else
SCAN_BLOCK = 1 << 20           # text formats are read (and checked for NUL bytes) in blocks of this size
_UTF8_BOM = b"\xef\xbb\xbf"
_UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")


def check_mesh_content(path, suffix: str, size: int, available: int | None = None) -> bool:
    """Check a mesh file by what it holds before it is read whole; returns True for a text file.

    Reads at most the first and last :data:`SNIFF_BYTES` (and a PLY header). Raises MeshError for binary
    data (NUL bytes) or UTF-16 in a text format, a binary PLY/STL/GLB whose size disagrees with its header,
    and a file whose parse needs more than the ``available`` memory (bytes; default: what the system says).
    """
    path = Path(path)
    head, tail = _head_and_tail(path, size)
    name = suffix[1:].upper()
    is_text = _is_text_format(path, suffix, head, size)
    if is_text:
        _check_text_ends(path, name, head, tail, size)
    _check_parse_memory(path, name, size, available)
    return is_text


def check_text_file(path, what: str, available: int | None = None) -> int:
    """The checks of :func:`check_mesh_content` for any text format (``what`` names it, e.g. "XYZ"):
    UTF-16, NUL bytes in the first / last 64 KiB, parse memory. Returns the file size."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise MeshError(path, f"cannot stat file ({exc})") from exc
    head, tail = _head_and_tail(path, size)
    _check_text_ends(path, what, head, tail, size)
    _check_parse_memory(path, what, size, available)
    return size


def _head_and_tail(path: Path, size: int) -> tuple[bytes, bytes]:
    try:
        with open(path, "rb") as fh:
            head = fh.read(SNIFF_BYTES)
            if size > 2 * SNIFF_BYTES:
                fh.seek(size - SNIFF_BYTES)
                tail = fh.read(SNIFF_BYTES)
            else:
                tail = b""
    except OSError as exc:
        raise MeshError(path, f"cannot read file ({exc})") from exc
    return head, tail


def _looks_utf16(head: bytes) -> bool:
    """A UTF-16 byte-order mark followed by mostly-ASCII characters (every other byte NUL), as a mesh or cloud
    text saved as UTF-16 is; binary data that merely starts with the two bytes is not."""
    if not head.startswith(_UTF16_BOMS):
        return False
    body = head[2:514]
    high = body[1::2] if head.startswith(b"\xff\xfe") else body[0::2]   # little / big endian high bytes
    return len(high) >= 2 and high.count(0) >= 0.9 * len(high)


def _check_text_ends(path: Path, name: str, head: bytes, tail: bytes, size: int) -> None:
    if _looks_utf16(head):
        raise MeshError(path, f"UTF-16 text ({name} file): the toolkit reads text files as UTF-8 or ASCII; "
                              "re-save it as UTF-8")
    for part, offset in ((head, 0), (tail, size - len(tail))):
        at = part.find(b"\x00")
        if at >= 0:
            raise MeshError(path, _nul_problem(name, offset + at, size))


def _check_parse_memory(path: Path, name: str, size: int, available: int | None) -> None:
    avail = available_memory_bytes() if available is None else available
    need = size * PARSE_BYTES_PER_FILE_BYTE
    if avail is not None and need > avail:
        raise MeshError(path, f"file too large to read here: {format_bytes(size)} of {name} needs about "
                              f"{format_bytes(need)} of memory to parse ({PARSE_BYTES_PER_FILE_BYTE} B per file "
                              f"byte), but {format_bytes(avail)} is available; simplify or split the model")


def _nul_problem(name: str, offset: int, size: int) -> str:
    return (f"binary data in a text {name} file: a NUL byte at byte {offset:,} of {size:,} (a padded, "
            "pre-allocated or corrupted file, not a text mesh)")


def _is_text_format(path: Path, suffix: str, head: bytes, size: int) -> bool:
    """Whether the file is a text format; checks binary headers against the file size on the way."""
    if suffix in (".obj", ".off", ".gltf"):
        return True
    if suffix == ".ply":
        return _check_ply_header(path, head, size)
    if suffix == ".stl":
        if len(head) >= 84:
            (n_tri,) = struct.unpack("<I", head[80:84])
            if 84 + 50 * n_tri == size:
                return False  # binary STL: 80-byte header, triangle count, 50 bytes per triangle
        if head.lstrip()[:5].lower() == b"solid":
            return True
        declared = f"its header declares {struct.unpack('<I', head[80:84])[0]:,} triangles" if len(head) >= 84 \
            else "it is shorter than a binary STL header"
        raise MeshError(path, f"neither ASCII STL (no 'solid' line) nor binary STL: {declared}, which needs "
                              f"{84 + 50 * struct.unpack('<I', head[80:84])[0] if len(head) >= 84 else 84:,} bytes, "
                              f"but the file has {size:,} (truncated or padded)")
    if suffix == ".glb":
        if len(head) < 12 or head[:4] != b"glTF":
            raise MeshError(path, "not a GLB file (no 'glTF' magic in its first 4 bytes)")
        (length,) = struct.unpack("<I", head[8:12])
        if length != size:
            what = "truncated" if length > size else "followed by data that is not part of it"
            raise MeshError(path, f"GLB header declares {length:,} bytes but the file has {size:,} ({what})")
        return False
    return False


_PLY_TYPES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _check_ply_header(path: Path, head: bytes, size: int) -> bool:
    """True for ASCII PLY. For binary PLY: the declared elements must fit the file (a list property counts
    as a triangle), and a file much longer than that must not end in NUL padding."""
    if not head.startswith(b"ply"):
        raise MeshError(path, "not a PLY file (no 'ply' magic)")
    end = head.find(b"end_header")
    if end < 0:
        raise MeshError(path, f"PLY header has no end_header in its first {SNIFF_BYTES // 1024} KiB")
    header_end = head.find(b"\n", end)
    header_end = len(head) if header_end < 0 else header_end + 1
    lines = head[:end].decode("ascii", "replace").splitlines()
    fmt = next((ln.split()[1] for ln in lines if ln.startswith("format") and len(ln.split()) > 1), None)
    if fmt is None:
        raise MeshError(path, "PLY header has no 'format' line")
    if fmt == "ascii":
        return True
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        raise MeshError(path, f"PLY format {fmt!r} unknown (ascii, binary_little_endian, binary_big_endian)")
    minimum = 0
    count = 0
    for ln in lines:
        parts = ln.split()
        if len(parts) == 3 and parts[0] == "element":
            try:
                count = int(parts[2])
            except ValueError:
                raise MeshError(path, f"PLY header: bad element count {parts[2]!r} in {ln.strip()!r}") from None
            if count < 0:
                raise MeshError(path, f"PLY header: negative element count in {ln.strip()!r}")
        elif len(parts) >= 3 and parts[0] == "property":
            if parts[1] == "list" and len(parts) >= 5:
                n_size, i_size = _PLY_TYPES.get(parts[2]), _PLY_TYPES.get(parts[3])
                if n_size is None or i_size is None:
                    raise MeshError(path, f"PLY header: unknown type in {ln.strip()!r}")
                minimum += count * (n_size + 3 * i_size)
            else:
                t = _PLY_TYPES.get(parts[1])
                if t is None:
                    raise MeshError(path, f"PLY header: unknown property type in {ln.strip()!r}")
                minimum += count * t
    body = size - header_end
    if body < minimum:
        raise MeshError(path, f"truncated binary PLY: its header declares elements needing at least "
                              f"{minimum:,} bytes, but only {body:,} follow the header")
    return False


def _scan_text(path: Path, size: int, what: str) -> None:
    """Read a text file in blocks, refusing it at the first NUL byte (bounded memory). what: "OBJ", ..."""
    with open(path, "rb") as fh:
        offset = 0
        while True:
            block = fh.read(SCAN_BLOCK)
            if not block:
                return
            at = block.find(b"\x00")
            if at >= 0:
                raise MeshError(path, _nul_problem(what, offset + at, size))
            offset += len(block)


def read_text_checked(path, size: int | None = None, what: str = "OBJ") -> str:
    """A text file (a mesh, a point list) -> str. First scanned in 1 MiB blocks for NUL bytes (constant
    memory: a file of zeros is refused at its first block), then read whole; UTF-8 with or without a
    byte-order mark, line endings normalised to LF. ``size``: the file's size (for messages; default: stat)."""
    path = Path(path)
    try:
        size = path.stat().st_size if size is None else size
        _scan_text(path, size, what)
        raw = path.read_bytes()
    except OSError as exc:
        raise MeshError(path, f"cannot read file ({exc})") from exc
    start = len(_UTF8_BOM) if raw.startswith(_UTF8_BOM) else 0
    text = (raw[start:] if start else raw).decode("utf-8", errors="replace")
    del raw
    if "\ufeff" in text:  # a byte-order mark inside (files concatenated): not part of any keyword
        text = text.replace("\ufeff", "")
    if "\r" in text:  # CRLF (Windows) and CR-only (old Mac) line endings
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


# Coordinate range the toolkit can process. Beyond MAX_ABS_COORD, squared distances and face areas overflow
# float32 (sqrt(3.4e38) ~ 1.8e19) and normalising squeezes the rest of the model below float32's resolution;
# below MIN_EXTENT a model's areas (~extent^2) underflow float32. Real models (metres, millimetres) sit far
# inside both bounds, so a file outside them is reported as what it is, not scored as a degenerate shape.
MAX_ABS_COORD = 1e12
MIN_EXTENT = 1e-12


def _validate_arrays(path, vertices: np.ndarray, faces: np.ndarray) -> None:
    if len(vertices) == 0:
        raise MeshError(path, "no vertices")
    if len(faces) == 0:
        raise MeshError(path, "no faces")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(path, f"face index out of range (indices {faces.min()}..{faces.max()}, "
                              f"{len(vertices)} vertices)")
    finite = np.isfinite(vertices)
    if not np.all(finite):
        bad = int((~finite).any(axis=1).sum())
        kinds = "NaN" if np.isnan(vertices).any() else ""
        if np.isinf(vertices).any():
            kinds += (" and " if kinds else "") + "inf"
        raise MeshError(path, f"non-finite coordinates: {bad} vertices have {kinds} (a value written as "
                              "nan/inf, or beyond float64's range ~1.8e308: float overflow)")
    # All vertices, referenced or not: later stages normalise by the bounds of every vertex.
    peak = float(np.abs(vertices).max())
    if peak > MAX_ABS_COORD:
        raise MeshError(path, f"float overflow: coordinates reach {peak:.3g}, beyond the {MAX_ABS_COORD:.0e} the "
                              "toolkit can process (areas and squared distances overflow); rescale the model")
    extent = float((vertices.max(axis=0) - vertices.min(axis=0)).max())
    if 0.0 < extent < MIN_EXTENT:
        raise MeshError(path, f"float underflow: the model's extent is {extent:.3g}, below the {MIN_EXTENT:.0e} "
                              "the toolkit can process (face areas underflow float32); rescale the model")


def _read_obj(path: Path, size: int | None = None):
    r"""Strict OBJ reader: returns vertices (V, 3) float64, triangles (F, 3) int64, number of parts.

    Vectorised: lines are classified in one pass, numbers converted in bulk, polygons fan-triangulated per
    polygon size. Legal OBJ syntax is accepted (indentation, ``# comments`` after data, ``\`` line
    continuations, negative indices, polygons, a byte-order mark, CRLF or CR-only line ends); any malformed
    line raises MeshError with its line number: a face with fewer than 3 corners (a bare ``f``), a
    non-numeric value, index 0, a face referring to a vertex defined only after it, ``vt``/``vn`` indices
    out of range (also indices too large for 64 bits).
    """
    text = read_text_checked(path, path.stat().st_size if size is None else size)
    if "\\\n" in text:
        text = _OBJ_CONTINUATION.sub(" ", text)  # a trailing backslash joins the next line
    fast = _read_obj_fast(text)
    if fast is not None:
        return fast
    # General path: comments off (line breaks kept, so line numbers stay right), one regex pass per line kind.
    text = _OBJ_COMMENT.sub("", text)
    vertex_rows = _OBJ_V.findall(text)
    face_rows = _OBJ_F.findall(text)
    if not vertex_rows and not face_rows:
        raise MeshError(path, "not an OBJ mesh (no 'v' or 'f' lines)")
    groups = set(_OBJ_GROUP.findall(text))
    vertices = _parse_obj_vertices(path, vertex_rows)
    faces = _parse_obj_faces(path, text, face_rows)
    return vertices, faces, max(1, len(groups))


def _read_obj_fast(text: str):
    """Fast path for the common case (every ``v`` line has exactly 3 numbers, every ``f`` line is a triangle
    of positive indices, with optional ``/vt/vn``): C-speed regex + ``np.fromstring``. Returns None whenever
    anything is unusual, and the strict general path then parses (and reports errors exactly)."""
    n_v = text.count("\nv ") + text.startswith("v ")
    n_f = text.count("\nf ") + text.startswith("f ")
    if n_v == 0 or n_f == 0 or "\t" in text:
        return None
    v_rows = _OBJ_V3.findall(text)
    f_rows = _OBJ_F3.findall(text)
    if len(v_rows) != n_v or len(f_rows) != n_f:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        vertices = np.fromstring(" ".join(v_rows), sep=" ")
        faces = np.fromstring(" ".join([i for row in f_rows for i in row]), sep=" ", dtype=np.int64)
    if vertices.size != 3 * n_v or faces.size != 3 * n_f or faces.min() < 1:
        return None
    faces = faces.reshape(-1, 3)
    if not _fast_references_ok(text, faces):
        return None  # the general path names the offending line
    groups = set(_OBJ_GROUP.findall(text))
    return vertices.reshape(-1, 3), faces - 1, max(1, len(groups))


def _fast_references_ok(text: str, faces: np.ndarray) -> bool:
    """Fast-path checks (vectorised): no face refers to a vertex defined after it, and no ``vt``/``vn``
    index exceeds the number of ``vt``/``vn`` lines. False sends the file to the general path."""
    b = np.frombuffer(text.encode("utf-8", errors="replace") + b"\n\n", dtype=np.uint8)
    starts = np.concatenate([[0], np.flatnonzero(b[:-3] == 10) + 1])
    first, second = b[starts], b[starts + 1]
    if np.any(first == 32) or np.any(first == 9):
        return False  # an indented line may be a vertex or face the fast regexes do not see
    if np.any(np.isin(first, (ord("v"), ord("f"))) & np.isin(second, (10, 13))):
        return False  # a bare "v" or "f" line: an error the general path names
    is_v = (first == ord("v")) & (second == ord(" "))
    is_f = (first == ord("f")) & (second == ord(" "))
    v_before_f = np.cumsum(is_v)[is_f]
    if len(v_before_f) != len(faces) or np.any(faces.max(axis=1) > v_before_f):
        return False
    for ref, count in ((_OBJ_VT_REF, "\nvt "), (_OBJ_VN_REF, "\nvn ")):
        refs = ref.findall(text)
        if refs:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                values = np.fromstring(" ".join(refs), sep=" ", dtype=np.int64)
            if values.size != len(refs) or values.min() < 1 or values.max() > text.count(count):
                return False
    return True


_NUM = r"[-+0-9.eE]+"
_OBJ_V3 = re.compile(rf"^v +({_NUM} +{_NUM} +{_NUM}) *\r?$", re.M)
_OBJ_F3 = re.compile(r"^f +(\d+)[/\d]* +(\d+)[/\d]* +(\d+)[/\d]* *\r?$", re.M)  # vertex index of v/vt/vn
_OBJ_VT_REF = re.compile(r" \d+/(\d+)")        # fast path only: "v/vt" and "v/vt/vn" corners
_OBJ_VN_REF = re.compile(r" \d+/\d*/(\d+)")
# A keyword is a whole word after optional indentation: "  v 1 2 3" is a vertex, "vt ..." is not, and a
# bare "f" (nothing after it) is a face line (with no corners: an error, never silently dropped).
_OBJ_V = re.compile(r"^[ \t]*v(?:[ \t]+(.*?))?[ \t]*\r?$", re.M)
_OBJ_F = re.compile(r"^[ \t]*f(?:[ \t]+(.*?))?[ \t]*\r?$", re.M)
_OBJ_VT = re.compile(r"^[ \t]*vt(?:[ \t]|\r?$)", re.M)
_OBJ_VN = re.compile(r"^[ \t]*vn(?:[ \t]|\r?$)", re.M)
_OBJ_GROUP = re.compile(r"^[ \t]*[og][ \t]+(.*)$", re.M)
_OBJ_COMMENT = re.compile(r"#[^\n]*")
_OBJ_CONTINUATION = re.compile(r"\\\r?\n")


def _parse_obj_vertices(path: Path, rows: list[str]) -> np.ndarray:
    split = [r.split() for r in rows]
    lengths = np.fromiter(map(len, split), dtype=np.int64, count=len(split))
    if len(split) and lengths.min() < 3:
        bad = rows[int(np.argmax(lengths < 3))]
        raise MeshError(path, f"malformed vertex line 'v {bad}' (truncated file?)")
    # x y z [w | r g b]: keep the first three numbers
    flat = [t for s in split for t in s[:3]]
    try:
        with np.errstate(over="ignore"):
            return np.array(flat, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        for r, s in zip(rows, split):
            try:
                [float(t) for t in s[:3]]
            except ValueError:
                raise MeshError(path, f"malformed vertex line 'v {r}'") from None
        raise


def _parse_obj_faces(path: Path, text: str, rows: list[str]) -> np.ndarray:
    if not rows:
        return np.zeros((0, 3), dtype=np.int64)

    f_matches = list(_OBJ_F.finditer(text))

    def lineno(i):  # only for error messages
        return text.count("\n", 0, f_matches[i].start()) + 1

    corners = [r.split() for r in rows]
    lengths = np.fromiter(map(len, corners), dtype=np.int64, count=len(corners))
    if lengths.min() < 3:
        i = int(np.argmax(lengths < 3))
        raise MeshError(path, f"line {lineno(i)}: face with fewer than 3 vertices 'f {rows[i]}' (truncated file?)")
    # Every corner is v, v/vt, v//vn or v/vt/vn; element k of the split is the v, vt or vn index.
    parts = [c.split("/") for s in corners for c in s]
    row_of = np.repeat(np.arange(len(rows)), lengths)

    def column(k, name):
        tokens = [p[k] if len(p) > k else "" for p in parts]
        present = np.array([t != "" for t in tokens])
        joined = "".join(tokens)
        # int() also takes "1_0" and non-ASCII digits; an OBJ index is ASCII digits with an optional sign.
        if not joined.isascii() or "_" in joined or " " in joined:
            bad = next(j for j, t in enumerate(tokens) if not t.isascii() or "_" in t or " " in t)
            raise MeshError(path, f"line {lineno(int(row_of[bad]))}: malformed face "
                                  f"'f {rows[int(row_of[bad])]}' (bad {name} index {tokens[bad]!r})")
        try:
            values = np.array([int(t) if t else 0 for t in tokens], dtype=np.int64)
        except ValueError:
            bad = next(j for j, t in enumerate(tokens) if t and not t.lstrip("+-").isdigit())
            raise MeshError(path, f"line {lineno(int(row_of[bad]))}: malformed face "
                                  f"'f {rows[int(row_of[bad])]}' (bad {name} index)") from None
        except OverflowError:  # beyond 64 bits: out of range of any file, said as such
            bad = next(j for j, t in enumerate(tokens) if t and abs(int(t)) >= 2 ** 63)
            raise MeshError(path, f"line {lineno(int(row_of[bad]))}: {name} index {tokens[bad]} out of range "
                                  f"(beyond 64 bits) in 'f {rows[int(row_of[bad])]}'") from None
        return values, present

    if any(len(p) > 3 for p in parts):
        j = next(j for j, p in enumerate(parts) if len(p) > 3)
        raise MeshError(path, f"line {lineno(int(row_of[j]))}: malformed face 'f {rows[int(row_of[j])]}'")
    flat, has_v = column(0, "vertex")
    if not has_v.all():
        i = int(row_of[np.argmax(~has_v)])
        raise MeshError(path, f"line {lineno(i)}: malformed face 'f {rows[i]}' (corner without a vertex index)")
    if np.any(flat == 0):
        i = int(row_of[np.argmax(flat == 0)])
        raise MeshError(path, f"line {lineno(i)}: face index 0 (OBJ indices start at 1)")
    # Indices refer to the elements defined so far (negative ones count back from there).
    f_starts = np.array([m.start() for m in f_matches], dtype=np.int64)
    v_starts = np.array([m.start() for m in _OBJ_V.finditer(text)], dtype=np.int64)
    n_before = np.searchsorted(v_starts, f_starts)[row_of]
    flat = np.where(flat > 0, flat, n_before + flat + 1)
    ahead = (flat > n_before) & (flat <= len(v_starts))
    if np.any(ahead):
        j = int(np.argmax(ahead))
        i = int(row_of[j])
        raise MeshError(path, f"line {lineno(i)}: face refers to vertex {flat[j]}, which is defined only after "
                              f"it ({n_before[j]} vertices before this line; faces before vertices)")
    for k, name, pattern in ((1, "vt", _OBJ_VT), (2, "vn", _OBJ_VN)):
        values, present = column(k, name)
        if not present.any():
            continue
        starts = np.array([m.start() for m in pattern.finditer(text)], dtype=np.int64)
        before = np.searchsorted(starts, f_starts)[row_of]
        resolved = np.where(values > 0, values, before + values + 1)
        bad = present & ((values == 0) | (resolved < 1) | (resolved > len(starts)))
        if np.any(bad):
            j = int(np.argmax(bad))
            i = int(row_of[j])
            raise MeshError(path, f"line {lineno(i)}: {name} index {values[j]} out of range "
                                  f"({len(starts)} '{name}' lines) in 'f {rows[i]}'")
    flat = flat - 1  # OBJ indices are 1-based
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    if len(np.unique(lengths)) == 1 and lengths[0] == 3:
        return flat.reshape(-1, 3)
    triangles, owners = [], []
    for n in np.unique(lengths):  # fan-triangulate polygons of each size at once
        rows_n = np.flatnonzero(lengths == n)
        poly = flat[starts[rows_n][:, None] + np.arange(n)]
        for j in range(1, n - 1):
            triangles.append(np.stack([poly[:, 0], poly[:, j], poly[:, j + 1]], axis=1))
            owners.append(rows_n * 1000 + j)  # keep file order: by row, then fan position
    order = np.argsort(np.concatenate(owners), kind="stable")
    return np.concatenate(triangles)[order]


def _read_with_trimesh(path: Path, suffix: str):
    try:
        loaded = trimesh.load(str(path), file_type=suffix[1:], force=None, process=False)
    except Exception as exc:  # trimesh raises many types for broken files
        raise MeshError(path, f"cannot parse {suffix[1:].upper()} file ({type(exc).__name__}: {exc})") from exc
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not geoms:
            raise MeshError(path, "scene contains no triangle meshes")
        parts = len(geoms)
        mesh = trimesh.util.concatenate(geoms)
    elif isinstance(loaded, trimesh.Trimesh):
        parts, mesh = 1, loaded
    else:
        raise MeshError(path, f"no triangle mesh in file (got {type(loaded).__name__})")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    return vertices, faces, parts


def write_ply_points(path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Write an (N, 3) point cloud (N may be 0) as binary little-endian PLY, atomically.

    colors: optional (N, 3) uint8 RGB.
    """
    from .fileio import atomic_path

    points = np.asarray(points, dtype="<f4").reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rows = np.empty(len(points), dtype=fields)
    rows["x"], rows["y"], rows["z"] = points.T
    if colors is not None:
        colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        rows["red"], rows["green"], rows["blue"] = colors.T
    names = {"<f4": "float", "u1": "uchar"}
    header = "ply\nformat binary_little_endian 1.0\n" f"element vertex {len(points)}\n"
    header += "".join(f"property {names[t]} {n}\n" for n, t in fields) + "end_header\n"
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header.encode("ascii"))
            fh.write(rows.tobytes())


def read_points(path) -> np.ndarray:
    """Read an (N, 3) float32 point cloud from ``.ply`` (vertices) or ``.npz`` (key ``points``)."""
    path = Path(path)
    if not path.is_file():
        raise MeshError(path, "no such point-cloud file")
    try:
        if path.suffix.lower() == ".npz":
            with np.load(path) as data:
                if "points" not in data:
                    raise MeshError(path, f"npz has no 'points' key (keys: {sorted(data.keys())})")
                pts = np.asarray(data["points"], dtype=np.float32)
        else:
            loaded = trimesh.load(str(path), process=False)
            if isinstance(loaded, trimesh.Scene) and not loaded.geometry:
                raise MeshError(path, "empty point cloud (0 points)")
            pts = np.asarray(loaded.vertices, dtype=np.float32)
    except MeshError:
        raise
    except Exception as exc:
        raise MeshError(path, f"cannot read point cloud ({type(exc).__name__}: {exc})") from exc
    if pts.ndim == 2 and pts.shape[1] == 3 and len(pts) == 0:
        raise MeshError(path, "empty point cloud (0 points)")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MeshError(path, f"expected an (N, 3) point cloud, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise MeshError(path, "point cloud has NaN or infinite coordinates")
    return pts
