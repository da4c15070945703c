"""The memories' file format: one ``.npz`` (arrays, plus a JSON header under ``"meta"``; no
pickle), written atomically, and read back member by member, each member's shape and dtype
checked against the bytes the zip really holds before anything is read. Also the random
generators' state as JSON."""

from __future__ import annotations

import json
import math
import os
import struct
import tempfile
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.lib import format as npformat

from mapreplay.memory.checks import is_integer


class MemoryFileError(ValueError):
    """A file that is not a saved memory of the expected kind, or is damaged."""


# ---------------------------------------------------------------------------------------------
# random-generator state as JSON (PCG64 holds 128-bit integers, too wide for an int64 array)

BIT_GENERATORS = {c.__name__: c for c in (np.random.PCG64, np.random.PCG64DXSM, np.random.MT19937,
                                          np.random.Philox, np.random.SFC64)}  # fmt: skip


def rng_state_json(rng: np.random.Generator) -> str:
    """The generator's state as JSON (MT19937, Philox and SFC64 hold arrays: written as lists)."""
    return json.dumps(rng.bit_generator.state, default=lambda a: a.tolist())


def rng_from_json(text: Any) -> np.random.Generator:
    """The generator :func:`rng_state_json` wrote; ``ValueError`` unless ``text`` is the state
    of one of numpy's bit generators (:data:`BIT_GENERATORS`, by class name). Touches no global
    state: the bit generator is made with a fixed seed, then given the saved state."""
    if not isinstance(text, str):
        raise ValueError(f"the random state must be a JSON string; got {type(text).__name__}")
    state = _json(text)
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if not isinstance(name, str) or name not in BIT_GENERATORS:
        raise ValueError(
            f"the random state names bit generator {name!r}; expected one of {', '.join(BIT_GENERATORS)}"
        )
    bit_gen = BIT_GENERATORS[name](0)
    try:
        bit_gen.state = state
    except (TypeError, ValueError, KeyError, IndexError, OverflowError) as exc:
        raise ValueError(f"the random state is not a valid {name} state ({exc!r})") from exc
    return np.random.Generator(bit_gen)


def _json(text: str) -> Any:
    """``json.loads``, refusing NaN, Infinity and numbers too large for a float (JSON allows
    none of them, Python's json module all)."""

    def constant(word: str) -> float:
        raise ValueError(f"the header holds {word}, a non-finite number")

    def finite(word: str) -> float:
        value = float(word)
        if not math.isfinite(value):
            raise ValueError(f"the header holds {word}, which is beyond float64")
        return value

    return json.loads(text, parse_constant=constant, parse_float=finite)


def header_int(meta: dict[str, Any], key: str, low: int = 0, high: int = 2**31 - 1) -> int:
    """The header's integer ``key``, in ``[low, high]``; ``ValueError`` naming it otherwise."""
    value = meta.get(key)
    if not is_integer(value) or not low <= value <= high:
        raise ValueError(f"header field {key!r} must be an integer from {low} to {high}; got {value!r}")
    return int(value)


# ---------------------------------------------------------------------------------------------
# the file format: one .npz, arrays plus a JSON header under "meta"; written atomically


def save_npz_atomic(
    path: str | os.PathLike[str], meta: dict[str, Any], arrays: dict[str, np.ndarray]
) -> None:
    """Write ``arrays`` and ``meta`` to ``path`` via a temporary file and a rename, so a crash
    mid-save never leaves a broken file where a good one was. ``~`` is the home folder; the
    file gets the mode the umask gives any new file; an ``OSError`` names ``path``."""
    from mapreplay.common.files import naming_target, new_file_mode

    path = Path(path).expanduser()
    if path.suffix != ".npz":  # np.savez would append .npz and the rename would miss it
        raise ValueError(f"memory files must end in .npz; got {str(path)!r}")
    if "meta" in arrays:
        raise ValueError("'meta' is reserved for the header")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            if hasattr(os, "fchmod"):  # mkstemp's 0o600 otherwise
                os.fchmod(fh.fileno(), new_file_mode())
            np.savez(fh, meta=np.array(json.dumps(meta)), **arrays)  # type: ignore[arg-type]
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and naming_target(exc, path) is not exc:
            raise naming_target(exc, path) from exc
        raise


MAX_HEADER_CHARS = 2**20  # the JSON header (a few KB; MT19937's state is the largest part, 7 KB)
# members of a memory file: a map has 33, a coverage memory 42; a zip's central directory lists
# each in 46 bytes plus its name and extras (about 100 bytes for np.savez's). Both are checked
# before zipfile reads the directory, which makes an object per entry (a file of 200k empty
# members cost 12x its size)
MAX_MEMBERS = 64
MAX_DIRECTORY_BYTES = MAX_MEMBERS * 512
# what a damaged zip or .npy header raises while it is parsed (zipfile and numpy.lib.format
# raise these for bad magic numbers, sizes, CRCs, flags, compression methods and headers)
_DAMAGED = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError, IndexError, TypeError,
            NotImplementedError, RuntimeError, struct.error, OverflowError, SyntaxError)  # fmt: skip


class Declared(NamedTuple):
    """A member of a memory file as its .npy header declares it (its data not read yet)."""

    shape: tuple[int, ...]
    dtype: np.dtype
    fortran: bool
    offset: int  # where the data starts in the member
    info: zipfile.ZipInfo

    @property
    def nbytes(self) -> int:
        return math.prod(self.shape) * self.dtype.itemsize


class MemoryFile:
    """A memory file open for reading: its JSON header (:attr:`meta`) and what each member
    declares (:attr:`declared`: shape and dtype from its .npy header), checked against the
    bytes the zip really holds before anything is read. :meth:`read` reads members only after
    their declared shapes and dtypes are what the caller expects, so ``load`` never reads (or
    allocates) more than the file holds; members must be stored, not compressed, as ``save``
    writes them, so the file's size bounds what a load can read. Use as a context manager."""

    def __init__(self, path: str | os.PathLike[str], kind: str | None):
        self.path = str(path)
        size = os.path.getsize(path)  # FileNotFoundError, as open() would raise
        self.named: set[str] = {"meta"}  # the members a loader has asked for (require, read)
        try:
            _check_directory(self.path, size)
            self._zip = zipfile.ZipFile(path)
        except (FileNotFoundError, MemoryFileError):
            raise
        except _DAMAGED as exc:
            raise MemoryFileError(f"{self.path!r} is not a readable memory file ({exc})") from exc
        try:
            self.declared = self._scan(size)
            self.meta = self._header(kind)
        except BaseException:
            self._zip.close()
            raise

    def __enter__(self) -> MemoryFile:
        return self

    def __exit__(self, *exc: Any) -> None:
        self._zip.close()

    def _error(self, what: str) -> MemoryFileError:
        return MemoryFileError(f"{self.path!r}: {what}")

    def _scan(self, size: int) -> dict[str, Declared]:
        out: dict[str, Declared] = {}
        try:
            infos = self._zip.infolist()
            for info in infos:
                if not info.filename.endswith(".npy"):
                    raise self._error(f"holds the member {info.filename!r}; a memory file holds only .npy "
                                      "members, as save() writes them")  # fmt: skip
                name = info.filename[:-4]
                if name in out:
                    raise self._error(f"holds the member {name!r} twice; save() writes each member once "
                                      "(a reader would see only one of the copies)")  # fmt: skip
                if info.compress_type != zipfile.ZIP_STORED:
                    raise self._error(
                        f"member {name!r} is compressed; memory files hold stored (uncompressed) "
                        "members, as save() writes them, so that a small file cannot expand to a "
                        "large memory"
                    )
                if info.flag_bits & 0x1:
                    raise self._error(f"member {name!r} is encrypted")
                if info.file_size > size or info.header_offset + info.compress_size > size:
                    raise self._error(f"member {name!r} claims {info.file_size} bytes; the file has {size}")
                with self._zip.open(info) as fh:
                    version = npformat.read_magic(fh)
                    if version == (1, 0):
                        shape, fortran, dtype = npformat.read_array_header_1_0(fh)
                    elif version == (2, 0):
                        shape, fortran, dtype = npformat.read_array_header_2_0(fh)
                    else:
                        raise self._error(f"member {name!r} has .npy format {version}; expected 1.0 or 2.0")
                    offset = fh.tell()
                if dtype.hasobject or any(not isinstance(s, int) or s < 0 for s in shape):
                    raise self._error(f"member {name!r} declares dtype {dtype} and shape {shape}")
                decl = Declared(tuple(shape), dtype, bool(fortran), offset, info)
                if offset + decl.nbytes != info.file_size:
                    raise self._error(
                        f"member {name!r} declares shape {decl.shape} of {dtype} ({decl.nbytes} bytes) but "
                        f"holds {info.file_size - offset} bytes"
                    )
                out[name] = decl
        except MemoryFileError:
            raise
        except _DAMAGED as exc:
            raise MemoryFileError(f"{self.path!r} is not a readable memory file ({exc})") from exc
        return out

    def _header(self, kind: str | None) -> dict[str, Any]:
        decl = self.declared.get("meta")
        if decl is None:
            raise MemoryFileError(f"{self.path!r} is not a mapreplay memory file (no header)")
        if decl.shape != () or decl.dtype.kind != "U" or decl.dtype.itemsize > 4 * MAX_HEADER_CHARS:
            raise self._error(f"the header must be one string of at most {MAX_HEADER_CHARS:,} characters; "
                              f"got shape {decl.shape}, dtype {decl.dtype}")  # fmt: skip
        text = str(self._read("meta", decl))
        try:
            meta = _json(text)
        except (ValueError, RecursionError) as exc:
            raise MemoryFileError(f"{self.path!r} has a damaged header ({exc})") from exc
        if kind is not None and (not isinstance(meta, dict) or meta.get("kind") != kind):
            got = meta.get("kind") if isinstance(meta, dict) else None
            raise MemoryFileError(f"{self.path!r} holds a {got!r}, expected a {kind!r} memory file")
        if not isinstance(meta, dict):
            raise MemoryFileError(f"{self.path!r} has a damaged header")
        return meta

    def _read(self, name: str, decl: Declared) -> np.ndarray:
        try:
            with self._zip.open(decl.info) as fh:
                fh.read(decl.offset)
                data = fh.read(decl.nbytes)
                if len(data) != decl.nbytes or fh.read(1):  # reading to the end checks the CRC
                    raise self._error(f"member {name!r} is truncated")
        except MemoryFileError:
            raise
        except _DAMAGED as exc:
            raise MemoryFileError(f"{self.path!r}: member {name!r} is damaged ({exc})") from exc
        arr = np.frombuffer(data, decl.dtype)
        if decl.fortran:
            return arr.reshape(decl.shape[::-1]).T
        return arr.reshape(decl.shape)

    def require(
        self, shapes: Mapping[str, tuple[int | None, ...]], dtypes: dict[str, Any] | None = None
    ) -> None:
        """Every named member present with the given shape (``None``: any length) and dtype
        (exactly), as declared; nothing is read."""
        self.named.update(shapes)
        require_arrays(self.path, self.declared, shapes)
        require_dtypes(self.path, self.declared, dtypes or {})

    def read(
        self, shapes: Mapping[str, tuple[int | None, ...]], dtypes: dict[str, Any]
    ) -> dict[str, np.ndarray]:
        """The named members (read-only arrays), once :meth:`require` accepts them."""
        self.require(shapes, dtypes)
        return {name: self._read(name, self.declared[name]) for name in shapes}

    def known(self, *names: str) -> None:
        """Members a loader knows but does not read (an older format's, rebuilt on load)."""
        self.named.update(names)

    def check_members(self) -> None:
        """``MemoryFileError`` naming the members no loader asked for: a file of its kind holds
        none (save() writes only its own), so such a file is damaged or was made by hand."""
        unknown = sorted(set(self.declared) - self.named)
        if unknown:
            names = ", ".join(repr(n) for n in unknown[:5]) + (" ..." if len(unknown) > 5 else "")
            raise self._error(f"holds members a {self.meta.get('kind')} file does not have: {names}")


def _check_directory(path: str, size: int) -> None:
    """``MemoryFileError`` when the zip's end record lists more than :data:`MAX_MEMBERS`
    members, or a central directory over :data:`MAX_DIRECTORY_BYTES`; read from the file's last
    bytes, before zipfile builds an object per entry. A file with no end record is left to
    zipfile to refuse."""
    with open(path, "rb") as fh:
        tail = min(size, 22 + 65535)  # the end record and the longest comment
        fh.seek(size - tail)
        data = fh.read(tail)
        at = data.rfind(b"PK\x05\x06")
        if at < 0 or len(data) - at < 22:
            return
        entries, directory = struct.unpack("<10xHL6x", data[at : at + 22])
        locator = data[at - 20 : at] if at >= 20 else b""
        if (entries == 0xFFFF or directory == 0xFFFFFFFF) and locator[:4] == b"PK\x06\x07":
            (record,) = struct.unpack("<8xQ4x", locator)  # the zip64 end record's offset
            if 0 <= record <= size - 56:
                fh.seek(record)
                big = fh.read(56)
                if big[:4] == b"PK\x06\x06":
                    entries, directory = struct.unpack("<32xQQ8x", big)
    if entries > MAX_MEMBERS or directory > MAX_DIRECTORY_BYTES:
        raise MemoryFileError(
            f"{path!r} lists {entries:,} members in a directory of {directory:,} bytes; a memory file "
            f"holds at most {MAX_MEMBERS} ({MAX_DIRECTORY_BYTES:,} bytes), as save() writes them"
        )


def open_npz(path: str | os.PathLike[str], kind: str | None) -> MemoryFile:
    """Open a file written by :func:`save_npz_atomic`; ``MemoryFileError`` unless it is a
    readable memory file of ``kind`` (any kind for ``None``)."""
    return MemoryFile(path, kind)


def load_npz_header(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Only the JSON header of a memory file (its other members are not read)."""
    with open_npz(path, None) as f:
        return f.meta


def require_arrays(path: Any, arrays: dict[str, Any], shapes: Mapping[str, tuple[int | None, ...]]) -> None:
    """Every named array present with the given shape (``None`` = any length)."""
    for name, shape in shapes.items():
        if name not in arrays:
            raise MemoryFileError(f"{str(path)!r} lacks the array {name!r}; the file is incomplete")
        got = arrays[name].shape
        if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got)):
            raise MemoryFileError(f"{str(path)!r}: array {name!r} has shape {got}, expected {shape}")


def require_dtypes(path: Any, arrays: dict[str, Any], dtypes: dict[str, Any]) -> None:
    """Every named array of exactly the given dtype (what ``save`` writes; nothing is cast)."""
    for name, dtype in dtypes.items():
        if arrays[name].dtype != np.dtype(dtype):
            raise MemoryFileError(
                f"{str(path)!r}: array {name!r} has dtype {arrays[name].dtype}, expected {np.dtype(dtype)}"
            )


def require_values(path: Any, name: str, arr: np.ndarray, low: float, high: float, rule: str = "") -> None:
    """Every value of ``arr`` finite and in ``[low, high]``; ``MemoryFileError`` naming the
    array, the rule and the first value that breaks it."""
    with np.errstate(invalid="ignore"):
        bad = ~((arr >= low) & (arr <= high))
    if bad.any():
        at = tuple(int(i) for i in np.argwhere(bad)[0])
        what = rule or f"must lie in [{low:g}, {high:g}]"
        where = at[0] if len(at) == 1 else at
        got = arr[at].item()
        raise MemoryFileError(f"{str(path)!r}: array {name!r} {what}; it holds {got!r} at index {where}")
