"""Read and write OpenFOAM volume fields and polyMesh files without calling OpenFOAM.

Supported, in both ``format ascii`` and ``format binary`` (raw little-endian data between the
parentheses; label and scalar widths from the header's ``arch`` entry, default 32/64 bits):

* ``internalField uniform <value>`` and ``nonuniform List<scalar|vector|...> N (...)``
  (also the compact ``N{value}`` form and empty ``0()`` lists);
* rewriting only the internalField of an existing field file: every byte before and after
  the entry (``dimensions``, the ``boundaryField`` block, comments) is kept verbatim;
* ``constant/polyMesh``: ``points`` (vectorField), ``faces`` (faceList or faceCompactList),
  ``owner``/``neighbour`` (labelList), ``boundary``; from these the cell centres and volumes
  are computed exactly as a finite-volume code defines them (triangle decomposition of faces
  about their point average, pyramid decomposition of cells about the average of their face
  centres), so no ``postProcess -func writeCellCentres`` run is needed;
* decomposed cases: ``processor*/constant/polyMesh/cellProcAddressing`` maps each
  processor's cells to the undecomposed mesh (gather/scatter helpers below).

Arrays are float64 ``(n,)`` for scalars and ``(n, 3)`` for vectors in mesh cell order.
Files are written through ``<name>.tmp`` and an atomic rename.
"""

from __future__ import annotations

import gzip
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coupling.foam.errors import FoamFormatError
from dem.atomic_write import write_bytes_atomic

#: Number of components of each OpenFOAM primitive type.
N_COMPONENTS = {
    "scalar": 1,
    "vector": 3,
    "sphericalTensor": 1,
    "symmTensor": 6,
    "tensor": 9,
    "label": 1,
}
_FIELD_CLASS_TYPE = {
    "volScalarField": "scalar",
    "volVectorField": "vector",
    "volSymmTensorField": "symmTensor",
    "volTensorField": "tensor",
    "volSphericalTensorField": "sphericalTensor",
}
_PUNCT = b"(){}[];"
_WS = b" \t\r\n\f\v"
_LIST_TYPE = re.compile(r"List<(\w+)>")
_BANNER = (
    "/*--------------------------------*- C++ -*----------------------------------*\\\n"
    "  Written by gravelfoam (coupling.foam.fields)\n"
    "\\*---------------------------------------------------------------------------*/\n"
)


# --------------------------------------------------------------------------- tokenizer


def read_foam_bytes(path: Path) -> bytes:
    """Return the bytes of an OpenFOAM file, or of ``<path>.gz`` (writeCompression on)."""
    path = Path(path)
    if not path.exists():
        gz = path.with_name(path.name + ".gz")
        if gz.is_file():
            return gzip.decompress(gz.read_bytes())
    return path.read_bytes()


class _Scanner:
    """Token reader over the bytes of an OpenFOAM file; raw binary blocks are read by size."""

    def __init__(self, data: bytes, path: Path | str = "<bytes>"):
        self.data = data
        self.pos = 0
        self.path = str(path)

    def error(self, message: str) -> FoamFormatError:
        """Return a format error naming the file and the byte offset."""
        return FoamFormatError(f"{self.path}: {message} (at byte {self.pos})")

    def skip(self) -> None:
        """Skip white space and ``//`` / ``/* */`` comments."""
        data, n = self.data, len(self.data)
        pos = self.pos
        while pos < n:
            c = data[pos : pos + 1]
            if c in _WS:
                pos += 1
            elif data.startswith(b"//", pos):
                end = data.find(b"\n", pos)
                pos = n if end < 0 else end + 1
            elif data.startswith(b"/*", pos):
                end = data.find(b"*/", pos + 2)
                if end < 0:
                    self.pos = pos
                    raise self.error("unterminated comment")
                pos = end + 2
            else:
                break
        self.pos = pos

    def token(self) -> str:
        """Return the next token (punctuation, quoted string or word); "" at end of file."""
        self.skip()
        data, pos = self.data, self.pos
        if pos >= len(data):
            return ""
        c = data[pos : pos + 1]
        if c in _PUNCT:
            self.pos = pos + 1
            return c.decode()
        if c == b'"':
            end = data.find(b'"', pos + 1)
            if end < 0:
                raise self.error("unterminated string")
            self.pos = end + 1
            return data[pos : end + 1].decode("utf-8", "replace")
        end = pos
        n = len(data)
        while end < n and data[end : end + 1] not in _WS and data[end : end + 1] not in _PUNCT:
            end += 1
        self.pos = end
        return data[pos:end].decode("utf-8", "replace")

    def expect(self, want: str) -> None:
        """Consume the next token and check that it equals ``want``."""
        got = self.token()
        if got != want:
            raise self.error(f"expected {want!r}, found {got!r}")

    def skip_entry_value(self) -> None:
        """Skip the value of a dictionary entry up to its ``;`` or the end of its ``{}``."""
        depth = 0
        while True:
            tok = self.token()
            if tok == "":
                raise self.error("unexpected end of file inside an entry")
            if tok in "([{" and len(tok) == 1:
                depth += 1
            elif tok in ")]}" and len(tok) == 1:
                depth -= 1
                if depth == 0 and tok == "}":
                    return
            elif tok == ";" and depth == 0:
                return


@dataclass(frozen=True)
class _Format:
    """Storage format of a file: binary flag and byte widths of labels and scalars."""

    binary: bool = False
    label_bytes: int = 4
    scalar_bytes: int = 8

    @property
    def scalar_dtype(self) -> np.dtype:
        """Little-endian float dtype of binary scalars."""
        return np.dtype("<f8" if self.scalar_bytes == 8 else "<f4")

    @property
    def label_dtype(self) -> np.dtype:
        """Little-endian integer dtype of binary labels."""
        return np.dtype("<i8" if self.label_bytes == 8 else "<i4")


def _format_of(header: dict[str, str]) -> _Format:
    """Return the storage format described by a FoamFile header."""
    binary = header.get("format", "ascii") == "binary"
    arch = header.get("arch", "").strip('"')
    label = re.search(r"label=(\d+)", arch)
    scalar = re.search(r"scalar=(\d+)", arch)
    if arch and "LSB" not in arch:
        raise FoamFormatError(f"big-endian OpenFOAM files are not supported (arch {arch!r})")
    return _Format(
        binary=binary,
        label_bytes=int(label.group(1)) // 8 if label else 4,
        scalar_bytes=int(scalar.group(1)) // 8 if scalar else 8,
    )


def _read_header(sc: _Scanner) -> dict[str, str]:
    """Parse the ``FoamFile { ... }`` block at the start of a file (scanner after it)."""
    sc.expect("FoamFile")
    sc.expect("{")
    header: dict[str, str] = {}
    while True:
        key = sc.token()
        if key == "}":
            return header
        if key == "":
            raise sc.error("unterminated FoamFile header")
        parts = []
        while (tok := sc.token()) != ";":
            if tok == "":
                raise sc.error("unterminated FoamFile header entry")
            parts.append(tok)
        header[key] = " ".join(parts).strip('"')


def read_header(path: Path) -> dict[str, str]:
    """Return the FoamFile header entries of a file (``format``, ``class``, ``object``, ...).

    Parameters
    ----------
    path : Path
        An OpenFOAM file.
    """
    sc = _Scanner(read_foam_bytes(path), path)
    return _read_header(sc)


# --------------------------------------------------------------------------- list parsing


def _closing_paren(data: bytes, start: int, nested: bool) -> int:
    """Return the index of the ``)`` closing a list whose ``(`` is just before ``start``."""
    if not nested:
        end = data.find(b")", start)
        return end
    view = np.frombuffer(data, dtype=np.uint8, offset=start)
    opens = np.flatnonzero(view == ord("("))
    closes = np.flatnonzero(view == ord(")"))
    # The k-th ")" closes the list when exactly k "(" come before it.
    hits = np.flatnonzero(np.searchsorted(opens, closes) == np.arange(closes.size))
    return -1 if hits.size == 0 else start + int(closes[hits[0]])


def _parse_ascii_numbers(chunk: bytes, dtype: type) -> np.ndarray:
    """Return all numbers in an ASCII chunk (parentheses ignored) as a flat array."""
    text = chunk.replace(b"(", b" ").replace(b")", b" ")
    try:
        return np.array(text.split(), dtype=dtype)
    except ValueError as exc:
        raise FoamFormatError(f"non-numeric entry in list: {exc}") from exc


def _read_value(sc: _Scanner, ncomp: int) -> np.ndarray:
    """Read one ASCII value: a number, or ``(c1 ... cn)``; return shape ``(ncomp,)``."""
    tok = sc.token()
    if tok == "(":
        comps = []
        while (t := sc.token()) != ")":
            comps.append(t)
        vals = np.array(comps, dtype=float)
    else:
        vals = np.array([tok], dtype=float)
    if vals.size != ncomp:
        raise sc.error(f"value has {vals.size} components, expected {ncomp}")
    return vals


def _read_list(sc: _Scanner, fmt: _Format, ncomp: int, is_label: bool = False) -> np.ndarray:
    """Read ``N (...)``, ``N{value}`` or ``N (raw bytes)`` at the scanner; return (N, ncomp)."""
    tok = sc.token()
    try:
        n = int(tok)
    except ValueError:
        raise sc.error(f"expected a list size, found {tok!r}") from None
    sc.skip()
    opener = sc.data[sc.pos : sc.pos + 1]
    sc.pos += 1
    dtype = int if is_label else float
    if opener == b"{":
        value = _read_value(sc, ncomp)
        sc.expect("}")
        return np.tile(value.astype(dtype), (n, 1))
    if opener != b"(":
        raise sc.error(f"expected '(' or '{{' after list size, found {opener!r}")
    if fmt.binary and n > 0:
        item = fmt.label_dtype if is_label else fmt.scalar_dtype
        nbytes = n * ncomp * item.itemsize
        raw = sc.data[sc.pos : sc.pos + nbytes]
        if len(raw) != nbytes:
            raise sc.error(f"binary list of {n} items truncated")
        sc.pos += nbytes
        sc.expect(")")
        arr = np.frombuffer(raw, dtype=item).astype(np.int64 if is_label else np.float64)
    else:
        end = _closing_paren(sc.data, sc.pos, nested=ncomp > 1)
        if end < 0:
            raise sc.error("unterminated list")
        arr = _parse_ascii_numbers(sc.data[sc.pos : end], np.int64 if is_label else np.float64)
        sc.pos = end + 1
    if arr.size != n * ncomp:
        raise sc.error(f"list declares {n} items of {ncomp} components, holds {arr.size} numbers")
    return arr.reshape(n, ncomp)


def _read_faces_ascii(sc: _Scanner) -> tuple[np.ndarray, np.ndarray]:
    """Read an ASCII faceList ``N ( k(a b c ...) ... )``; return (offsets, labels)."""
    n = int(sc.token())
    sc.expect("(")
    end = _closing_paren(sc.data, sc.pos, nested=True)
    if end < 0:
        raise sc.error("unterminated face list")
    nums = _parse_ascii_numbers(sc.data[sc.pos : end], np.int64)
    sc.pos = end + 1
    sizes = np.empty(n, dtype=np.int64)
    keep = np.ones(nums.size, dtype=bool)
    i = 0
    for f in range(n):
        k = int(nums[i])
        sizes[f] = k
        keep[i] = False
        i += k + 1
    if i != nums.size:
        raise sc.error("face list sizes do not match its contents")
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    return offsets, nums[keep]


# --------------------------------------------------------------------------- fields


@dataclass
class FoamField:
    """A volume field file as read from disk.

    Attributes
    ----------
    header : dict of str to str
        FoamFile header entries.
    value_type : str
        ``"scalar"``, ``"vector"``, ... (the primitive type of the internal field).
    uniform : bool
        True for ``internalField uniform <value>``.
    values : ndarray
        ``(n,)`` for scalars or ``(n, k)`` for k-component types; for a uniform field a
        single value: ``()``-shaped scalar array or ``(k,)``.
    dimensions : str
        The dimension set as written, e.g. ``"[0 1 -1 0 0 0 0]"`` ("" if absent).
    """

    header: dict[str, str]
    value_type: str
    uniform: bool
    values: np.ndarray
    dimensions: str = ""

    def internal_values(self, n_cells: int | None = None) -> np.ndarray:
        """Return the internal field as ``(n,)`` or ``(n, k)``; uniform fields need n_cells."""
        if not self.uniform:
            return self.values
        if n_cells is None:
            raise ValueError("a uniform internalField needs n_cells to be expanded")
        if self.values.ndim == 0:
            return np.full(n_cells, float(self.values))
        return np.tile(self.values, (n_cells, 1))


@dataclass(frozen=True)
class _InternalFieldSpan:
    """Location of the internalField entry in a file: bytes [start, end) incl. the ``;``."""

    start: int
    end: int


def _locate_internal_field(
    sc: _Scanner, fmt: _Format, default_type: str | None
) -> tuple[_InternalFieldSpan, str, bool, np.ndarray, str]:
    """Scan top-level entries to ``internalField``, parse it; return span, type and data."""
    dimensions = ""
    while True:
        sc.skip()
        key_start = sc.pos
        key = sc.token()
        if key == "":
            raise sc.error("no internalField entry")
        if key == "dimensions":
            parts = []
            while (tok := sc.token()) != ";":
                if tok == "":
                    raise sc.error("unterminated dimensions entry")
                parts.append(tok)
            dimensions = " ".join(parts).replace("[ ", "[").replace(" ]", "]")
            continue
        if key != "internalField":
            sc.skip_entry_value()
            continue
        kind = sc.token()
        if kind == "uniform":
            if default_type is None:
                raise sc.error("uniform internalField in a file of unknown field class")
            ncomp = N_COMPONENTS[default_type]
            value = _read_value(sc, ncomp)
            values = np.array(value[0]) if ncomp == 1 else value
            value_type, uniform = default_type, True
        elif kind == "nonuniform":
            list_word = sc.token()
            match = _LIST_TYPE.fullmatch(list_word)
            if match is None or match.group(1) not in N_COMPONENTS:
                raise sc.error(f"unsupported list type {list_word!r}")
            value_type = match.group(1)
            ncomp = N_COMPONENTS[value_type]
            arr = _read_list(sc, fmt, ncomp)
            values = arr[:, 0].copy() if ncomp == 1 else arr
            uniform = False
        else:
            raise sc.error(f"expected 'uniform' or 'nonuniform', found {kind!r}")
        sc.expect(";")
        return _InternalFieldSpan(key_start, sc.pos), value_type, uniform, values, dimensions


def read_field(path: Path) -> FoamField:
    """Read an OpenFOAM volume field file (ASCII or binary).

    Parameters
    ----------
    path : Path
        Field file, e.g. ``<case>/0/alpha.water``.

    Returns
    -------
    FoamField
        Header, value type, uniform flag and the internal values.

    Raises
    ------
    FoamFormatError
        If the file cannot be parsed.
    """
    path = Path(path)
    sc = _Scanner(read_foam_bytes(path), path)
    header = _read_header(sc)
    fmt = _format_of(header)
    default_type = _FIELD_CLASS_TYPE.get(header.get("class", ""))
    _, value_type, uniform, values, dims = _locate_internal_field(sc, fmt, default_type)
    return FoamField(header, value_type, uniform, values, dims)


def read_internal_field(path: Path, n_cells: int | None = None) -> np.ndarray:
    """Return the internal field of a volume field file as float64 ``(n,)`` or ``(n, 3)``.

    Parameters
    ----------
    path : Path
        Field file.
    n_cells : int or None
        Cell count; needed to expand a ``uniform`` field, and checked against a nonuniform one.
    """
    fld = read_field(path)
    values = fld.internal_values(n_cells)
    if n_cells is not None and values.shape[0] != n_cells:
        raise FoamFormatError(f"{path}: internalField has {values.shape[0]} cells, mesh {n_cells}")
    return values


def _format_number(x: float) -> str:
    """Return the shortest exact decimal text of a float (integers without ``.0``)."""
    text = repr(float(x))
    return text[:-2] if text.endswith(".0") else text


def _internal_field_text(values: np.ndarray, binary: bool, value_type: str | None) -> bytes:
    """Return the bytes of an ``internalField ...;`` entry for ``values``."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 1 and value_type not in (None, "scalar"):
        if arr.size != N_COMPONENTS[value_type]:
            raise ValueError(
                f"{value_type} field needs shape (n, {N_COMPONENTS[value_type]}) or a single "
                f"value, got shape {arr.shape}"
            )
    if arr.ndim == 0 or (arr.ndim == 1 and value_type not in (None, "scalar")):
        # A single value: written as uniform.
        if arr.ndim == 0:
            return f"internalField   uniform {_format_number(arr)};".encode()
        comps = " ".join(_format_number(v) for v in arr)
        return f"internalField   uniform ({comps});".encode()
    if arr.ndim == 1:
        type_name, ncomp = "scalar", 1
    elif arr.ndim == 2:
        ncomp = arr.shape[1]
        names = [k for k, v in N_COMPONENTS.items() if v == ncomp and k != "label"]
        type_name = value_type if value_type in names else (names[0] if names else "")
        if not type_name:
            raise ValueError(f"no OpenFOAM type has {ncomp} components")
    else:
        raise ValueError(f"field values must be 1-D or 2-D, got shape {arr.shape}")
    n = arr.shape[0]
    head = f"internalField   nonuniform List<{type_name}> \n{n}\n(".encode()
    if binary:
        body = np.ascontiguousarray(arr, dtype="<f8").tobytes()
        return head + body + b")\n;"
    if ncomp == 1:
        lines = "\n".join(map(repr, arr.tolist()))
    else:
        row = "(" + " ".join(["{!r}"] * ncomp) + ")"
        lines = "\n".join(map(row.format, *arr.T.tolist()))
    return head + b"\n" + lines.encode() + (b"\n" if n else b"") + b")\n;"


def _set_header_format(data: bytes, header_end: int, binary: bool) -> bytes:
    """Return the header bytes ``data[:header_end]`` with its ``format`` entry set."""
    head = data[:header_end].decode("utf-8", "replace")
    new = "binary" if binary else "ascii"
    head, count = re.subn(r"(\bformat\s+)\w+(\s*;)", rf"\g<1>{new}\g<2>", head, count=1)
    if count == 0:
        raise FoamFormatError("FoamFile header has no format entry")
    if binary and "arch" not in head:
        head = re.sub(
            r"(\bformat\s+binary\s*;)",
            r'\g<1>\n    arch        "LSB;label=32;scalar=64";',
            head,
            count=1,
        )
    return head.encode()


def write_internal_field(
    path: Path, values: np.ndarray, *, binary: bool | None = None, out_path: Path | None = None
) -> Path:
    """Replace the internalField of an existing field file, keeping everything else.

    Parameters
    ----------
    path : Path
        Existing field file (the template: header, dimensions, boundaryField).
    values : ndarray
        ``(n,)`` scalars or ``(n, 3)`` vectors (float, SI units); a 0-d array or a
        ``(3,)`` value for a vector field writes ``uniform``.
    binary : bool or None
        Output format; ``None`` keeps the file's format. Switching format is refused when
        the rest of the file holds nonuniform lists (they would be misread).
    out_path : Path or None
        Where to write; ``None`` overwrites ``path`` (atomically).

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
    data = read_foam_bytes(path)
    sc = _Scanner(data, path)
    header = _read_header(sc)
    header_end = sc.pos
    fmt = _format_of(header)
    default_type = _FIELD_CLASS_TYPE.get(header.get("class", ""))
    span, value_type, *_ = _locate_internal_field(sc, fmt, default_type)
    binary = fmt.binary if binary is None else bool(binary)
    head = data[:header_end]
    if binary != fmt.binary:
        rest = data[header_end : span.start] + data[span.end :]
        if b"nonuniform" in rest:
            raise FoamFormatError(
                f"{path}: cannot change format to {'binary' if binary else 'ascii'}: "
                "other entries hold nonuniform lists"
            )
        head = _set_header_format(data, header_end, binary)
    if binary and fmt.scalar_bytes != 8:
        raise FoamFormatError(f"{path}: only 64-bit scalars are written")
    arr = np.asarray(values, dtype=np.float64)
    if value_type == "scalar" and arr.ndim == 2 and arr.shape[1] == 1:
        arr = arr[:, 0]
    text = _internal_field_text(arr, binary, value_type)
    out = Path(out_path) if out_path is not None else path
    write_bytes_atomic(out, head + data[header_end : span.start] + text + data[span.end :])
    return out


def write_field(
    path: Path,
    values: np.ndarray,
    *,
    object_name: str | None = None,
    dimensions: str = "[0 0 0 0 0 0 0]",
    boundary_field: str | dict[str, str] = "",
    location: str | None = None,
    binary: bool = False,
    vector: bool | None = None,
) -> Path:
    """Write a new volume field file (volScalarField or volVectorField).

    Parameters
    ----------
    path : Path
        Output file, e.g. ``<case>/0/alphaSolid``.
    values : ndarray
        ``(n,)`` scalars or ``(n, 3)`` vectors; 0-d / ``(3,)`` for a uniform value.
    object_name : str or None
        The header's ``object`` (default: the file name).
    dimensions : str
        Dimension set, e.g. ``"[0 1 -1 0 0 0 0]"`` for m/s.
    boundary_field : str or dict of str to str
        Body of the ``boundaryField`` block: raw text, or ``{patch: "type zeroGradient;"}``.
    location : str or None
        The header's ``location`` (default: the parent folder name).
    binary : bool
        Write ``format binary``.
    vector : bool or None
        Field class volVectorField; ``None``: vector if ``values`` is 2-D.
    """
    path = Path(path)
    arr = np.asarray(values, dtype=np.float64)
    is_vector = arr.ndim == 2 if vector is None else bool(vector)
    if arr.ndim == 2 and arr.shape[1] != 3:
        raise ValueError(f"vector field values must have shape (n, 3), got {arr.shape}")
    cls = "volVectorField" if is_vector else "volScalarField"
    if isinstance(boundary_field, dict):
        body = "".join(
            f"    {patch}\n    {{\n        {entries.strip()}\n    }}\n"
            for patch, entries in boundary_field.items()
        )
    else:
        body = boundary_field
    arch = '    arch        "LSB;label=32;scalar=64";\n' if binary else ""
    header = (
        _BANNER + "FoamFile\n{\n    version     2.0;\n"
        f"    format      {'binary' if binary else 'ascii'};\n"
        f"    class       {cls};\n{arch}"
        f'    location    "{location if location is not None else path.parent.name}";\n'
        f"    object      {object_name or path.name};\n}}\n\n"
        f"dimensions      {dimensions};\n\n"
    ).encode()
    text = _internal_field_text(arr, binary, "vector" if is_vector else "scalar")
    tail = f"\n\nboundaryField\n{{\n{body}}}\n".encode()
    write_bytes_atomic(path, header + text + tail)
    return path


# --------------------------------------------------------------------------- mesh


def read_label_list(path: Path) -> np.ndarray:
    """Read a labelList file (owner, neighbour, cellProcAddressing, ...) as int64 ``(n,)``."""
    path = Path(path)
    sc = _Scanner(read_foam_bytes(path), path)
    fmt = _format_of(_read_header(sc))
    return _read_list(sc, fmt, 1, is_label=True)[:, 0]


def read_points(path: Path) -> np.ndarray:
    """Read a vectorField file (``polyMesh/points``) as float64 ``(n, 3)`` in m."""
    path = Path(path)
    sc = _Scanner(read_foam_bytes(path), path)
    fmt = _format_of(_read_header(sc))
    return _read_list(sc, fmt, 3)


def read_faces(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``polyMesh/faces`` (faceList or faceCompactList, ASCII or binary).

    Returns
    -------
    offsets : ndarray of int64, shape (n_faces + 1,)
        Face f has the point labels ``labels[offsets[f]:offsets[f + 1]]``.
    labels : ndarray of int64, shape (offsets[-1],)
        Point labels of all faces, in order.
    """
    path = Path(path)
    sc = _Scanner(read_foam_bytes(path), path)
    header = _read_header(sc)
    fmt = _format_of(header)
    if header.get("class") == "faceCompactList":
        offsets = _read_list(sc, fmt, 1, is_label=True)[:, 0]
        labels = _read_list(sc, fmt, 1, is_label=True)[:, 0]
        if offsets.size == 0 or offsets[-1] != labels.size:
            raise FoamFormatError(f"{path}: face offsets do not match the label list")
        return offsets, labels
    if fmt.binary:
        raise FoamFormatError(f"{path}: binary faceList is not supported (faceCompactList is)")
    return _read_faces_ascii(sc)


def read_boundary(path: Path) -> dict[str, dict[str, str]]:
    """Read ``polyMesh/boundary``: ``{patch: {"type": ..., "nFaces": ..., "startFace": ...}}``."""
    path = Path(path)
    sc = _Scanner(read_foam_bytes(path), path)
    _read_header(sc)
    int(sc.token())
    sc.expect("(")
    patches: dict[str, dict[str, str]] = {}
    while (name := sc.token()) != ")":
        if name == "":
            raise sc.error("unterminated boundary list")
        sc.expect("{")
        entries: dict[str, str] = {}
        while (key := sc.token()) != "}":
            parts = []
            depth = 0
            while True:
                tok = sc.token()
                if tok in ("(", "["):
                    depth += 1
                elif tok in (")", "]"):
                    depth -= 1
                elif tok == ";" and depth == 0:
                    break
                if tok == "":
                    raise sc.error("unterminated patch entry")
                parts.append(tok)
            entries[key] = " ".join(parts)
        patches[name] = entries
    return patches


def _n_cells_from_note(header: dict[str, str]) -> int | None:
    """Return nCells from an owner file's ``note`` entry, if present."""
    match = re.search(r"nCells:\s*(\d+)", header.get("note", ""))
    return int(match.group(1)) if match else None


def _is_foam_file(path: Path) -> bool:
    """True if ``path`` or its compressed form ``<path>.gz`` is a file."""
    return path.is_file() or path.with_name(path.name + ".gz").is_file()


def polymesh_dir(case_dir: Path) -> Path:
    """Return ``<case_dir>/constant/polyMesh`` (or ``case_dir`` if it is a polyMesh folder)."""
    case_dir = Path(case_dir)
    if _is_foam_file(case_dir / "owner"):
        return case_dir
    return case_dir / "constant" / "polyMesh"


def read_n_cells(case_dir: Path) -> int:
    """Return the number of cells of a case's mesh (from the owner header, else owner data)."""
    owner_path = polymesh_dir(case_dir) / "owner"
    n = _n_cells_from_note(read_header(owner_path))
    if n is not None:
        return n
    owner = read_label_list(owner_path)
    neighbour = read_label_list(owner_path.with_name("neighbour"))
    return int(max(owner.max(initial=-1), neighbour.max(initial=-1)) + 1)


@dataclass
class PolyMesh:
    """An OpenFOAM polyMesh as arrays.

    Attributes
    ----------
    points : ndarray, shape (n_points, 3)
        Point coordinates in m.
    face_offsets : ndarray of int64, shape (n_faces + 1,)
        CSR offsets into ``face_labels``.
    face_labels : ndarray of int64
        Point labels of the faces.
    owner : ndarray of int64, shape (n_faces,)
        Owner cell of each face.
    neighbour : ndarray of int64, shape (n_internal_faces,)
        Neighbour cell of each internal face.
    n_cells : int
        Number of cells.
    patches : dict
        Boundary patches from ``polyMesh/boundary``.
    """

    points: np.ndarray
    face_offsets: np.ndarray
    face_labels: np.ndarray
    owner: np.ndarray
    neighbour: np.ndarray
    n_cells: int
    patches: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def n_faces(self) -> int:
        """Number of faces."""
        return int(self.face_offsets.size - 1)

    def face_centres_and_areas(self) -> tuple[np.ndarray, np.ndarray]:
        """Return face centres ``(n_faces, 3)`` in m and area vectors ``(n_faces, 3)`` in m^2.

        Each face is split into triangles (edge, point average); the centre is the
        area-weighted mean of the triangle centroids, the area vector the sum of the
        triangle area vectors (pointing out of the owner cell).
        """
        offsets, labels, pts = self.face_offsets, self.face_labels, self.points
        sizes = np.diff(offsets)
        face_of = np.repeat(np.arange(self.n_faces), sizes)
        p = pts[labels]
        avg = np.zeros((self.n_faces, 3))
        for k in range(3):
            avg[:, k] = np.bincount(face_of, weights=p[:, k], minlength=self.n_faces)
        avg /= sizes[:, None]
        nxt = np.arange(labels.size) + 1
        nxt[offsets[1:] - 1] = offsets[:-1]
        q = pts[labels[nxt]]
        c = avg[face_of]
        tri_n = 0.5 * np.cross(q - p, c - p)
        tri_c = (p + q + c) / 3.0
        area = np.zeros((self.n_faces, 3))
        for k in range(3):
            area[:, k] = np.bincount(face_of, weights=tri_n[:, k], minlength=self.n_faces)
        unit = area / np.linalg.norm(area, axis=1, keepdims=True)
        w = np.einsum("ij,ij->i", tri_n, unit[face_of])
        wsum = np.bincount(face_of, weights=w, minlength=self.n_faces)
        centre = np.zeros((self.n_faces, 3))
        for k in range(3):
            centre[:, k] = np.bincount(face_of, weights=w * tri_c[:, k], minlength=self.n_faces)
        centre /= wsum[:, None]
        return centre, area

    def cell_centres_and_volumes(self) -> tuple[np.ndarray, np.ndarray]:
        """Return cell centres ``(n_cells, 3)`` in m and cell volumes ``(n_cells,)`` in m^3.

        Each cell is split into pyramids (face, average of the cell's face centres); the
        volume is the pyramid sum, the centre the volume-weighted pyramid centroid.
        """
        fc, sf = self.face_centres_and_areas()
        n_int = self.neighbour.size
        cells = np.concatenate([self.owner, self.neighbour])
        faces = np.concatenate([np.arange(self.n_faces), np.arange(n_int)])
        sign = np.concatenate([np.ones(self.n_faces), -np.ones(n_int)])
        count = np.bincount(cells, minlength=self.n_cells).astype(float)
        est = np.zeros((self.n_cells, 3))
        for k in range(3):
            est[:, k] = np.bincount(cells, weights=fc[faces, k], minlength=self.n_cells)
        est /= count[:, None]
        pyr3 = sign * np.einsum("ij,ij->i", sf[faces], fc[faces] - est[cells])
        pyr_c = 0.75 * fc[faces] + 0.25 * est[cells]
        vol3 = np.bincount(cells, weights=pyr3, minlength=self.n_cells)
        centre = np.zeros((self.n_cells, 3))
        for k in range(3):
            centre[:, k] = np.bincount(cells, weights=pyr3 * pyr_c[:, k], minlength=self.n_cells)
        centre /= vol3[:, None]
        return centre, vol3 / 3.0

    def cell_centres(self) -> np.ndarray:
        """Return cell centres ``(n_cells, 3)`` in m."""
        return self.cell_centres_and_volumes()[0]

    def cell_volumes(self) -> np.ndarray:
        """Return cell volumes ``(n_cells,)`` in m^3."""
        return self.cell_centres_and_volumes()[1]


def read_poly_mesh(case_dir: Path) -> PolyMesh:
    """Read ``constant/polyMesh`` of a case (or a polyMesh folder) into a :class:`PolyMesh`."""
    mesh_dir = polymesh_dir(case_dir)
    if not _is_foam_file(mesh_dir / "owner"):
        raise FileNotFoundError(f"no OpenFOAM mesh in {mesh_dir} (run blockMesh first)")
    points = read_points(mesh_dir / "points")
    offsets, labels = read_faces(mesh_dir / "faces")
    owner = read_label_list(mesh_dir / "owner")
    neighbour = read_label_list(mesh_dir / "neighbour")
    if owner.size != offsets.size - 1:
        raise FoamFormatError(f"{mesh_dir}: {owner.size} owners for {offsets.size - 1} faces")
    n_cells = _n_cells_from_note(read_header(mesh_dir / "owner"))
    if n_cells is None:
        n_cells = int(max(owner.max(initial=-1), neighbour.max(initial=-1)) + 1)
    has_boundary = _is_foam_file(mesh_dir / "boundary")
    patches = read_boundary(mesh_dir / "boundary") if has_boundary else {}
    return PolyMesh(points, offsets, labels, owner, neighbour, n_cells, patches)


# --------------------------------------------------------------------------- decomposed cases


def processor_dirs(case_dir: Path) -> list[Path]:
    """Return the ``processor<N>`` folders of a case sorted by N."""
    found = []
    for p in Path(case_dir).glob("processor*"):
        suffix = p.name[len("processor") :]
        if p.is_dir() and suffix.isdigit():
            found.append((int(suffix), p))
    return [p for _, p in sorted(found)]


def read_cell_proc_addressing(case_dir: Path) -> list[np.ndarray]:
    """Return, per processor, the global cell index of each local cell (int64 arrays)."""
    procs = processor_dirs(case_dir)
    if not procs:
        raise FileNotFoundError(f"no processor* folders in {case_dir} (run decomposePar)")
    return [read_label_list(p / "constant" / "polyMesh" / "cellProcAddressing") for p in procs]


def gather_decomposed(parts: list[np.ndarray], addressing: list[np.ndarray]) -> np.ndarray:
    """Assemble per-processor cell arrays into one array in undecomposed cell order.

    Parameters
    ----------
    parts : list of ndarray
        Per processor ``(n_local,)`` or ``(n_local, k)``.
    addressing : list of ndarray
        From :func:`read_cell_proc_addressing`.
    """
    if len(parts) != len(addressing):
        raise ValueError(f"{len(parts)} parts for {len(addressing)} processors")
    n = sum(a.size for a in addressing)
    first = np.asarray(parts[0])
    out = np.empty((n, *first.shape[1:]), dtype=np.float64)
    seen = np.zeros(n, dtype=bool)
    for part, addr in zip(parts, addressing, strict=True):
        part = np.asarray(part)
        if part.shape[0] != addr.size:
            raise ValueError(f"part has {part.shape[0]} cells, addressing {addr.size}")
        out[addr] = part
        seen[addr] = True
    if not seen.all():
        raise ValueError("cellProcAddressing does not cover every cell")
    return out


def scatter_decomposed(values: np.ndarray, addressing: list[np.ndarray]) -> list[np.ndarray]:
    """Split an undecomposed cell array into per-processor arrays (inverse of gather)."""
    values = np.asarray(values)
    return [values[addr] for addr in addressing]
