"""Reading and writing trained networks as ``.npz`` files (numpy only, no torch).

Layout of a network file (format version 1), one array per key:

=================  ==============================  ======================================
key                dtype, shape                    meaning
=================  ==============================  ======================================
``format_version`` int64, ()                       1
``n_layers``       int64, ()                       number of affine layers ``L``
``activation``     unicode, ()                     hidden activation, e.g. ``"tanh"``
``W0 .. W{L-1}``   float64, (out_k, in_k)          layer matrices
``b0 .. b{L-1}``   float64, (out_k,)               layer offsets
``x_mean, x_std``  float64, (n_inputs,)            input standardization
``y_mean, y_std``  float64, (n_outputs,)           output standardization
``metadata_json``  uint8, (n_bytes,)               UTF-8 JSON object, see below
=================  ==============================  ======================================

The metadata object records what the net is for and what it has seen; the trainer
(:func:`nnwarp.nn.train.train_mlp`) fills the keys in :data:`METADATA_KEYS`:
``material``, ``hidden``, ``activation``, ``poisson_range`` ``[lo, hi]``,
``feature_min``/``feature_max`` (7 each), ``feature_p01``/``feature_p99`` (1st and 99th
percentile per feature), ``n_train``, ``dataset_checksum``, ``seed``, ``epochs``,
``final_train_loss``, ``final_val_loss``, ``torch_version`` and ``created``.

Files are loaded with ``allow_pickle=False``: an array of Python objects is refused,
never unpickled.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from nnwarp.errors import NetFileError, ParameterError
from nnwarp.fem.materials import canonical_material
from nnwarp.files import ARCHIVE_ERRORS, atomic_path
from nnwarp.nn.features import FEATURE_NAMES
from nnwarp.nn.mlp import MLP

__all__ = ["FORMAT_VERSION", "METADATA_KEYS", "load_net", "read_arrays", "save_net"]

#: Version written by :func:`save_net`; :func:`load_net` reads this version only.
FORMAT_VERSION = 1

#: Metadata keys the trainer writes; ``load_net(..., require_metadata=True)`` checks them.
METADATA_KEYS: tuple[str, ...] = (
    "material",
    "hidden",
    "activation",
    "poisson_range",
    "feature_min",
    "feature_max",
    "feature_p01",
    "feature_p99",
    "n_train",
    "dataset_checksum",
    "seed",
    "epochs",
    "final_train_loss",
    "final_val_loss",
    "torch_version",
    "created",
)

_NORM_KEYS = ("x_mean", "x_std", "y_mean", "y_std")


def _json_default(obj: Any) -> Any:
    """Convert numpy values to JSON-native ones (used by ``json.dumps``)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"metadata value of type {type(obj).__name__} is not JSON-serializable")


def _encode_metadata(metadata: dict[str, Any]) -> np.ndarray:
    try:
        text = json.dumps(metadata, default=_json_default, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"network metadata cannot be written as JSON: {exc}") from exc
    return np.frombuffer(text.encode("utf-8"), dtype=np.uint8).copy()


def save_net(path: str | os.PathLike[str], mlp: MLP) -> Path:
    """Write a network to ``path`` as an ``.npz`` file, atomically.

    The archive is written to a temporary file in the destination directory and moved
    over ``path`` with :func:`os.replace`, so a reader never sees a half-written file
    and an interrupted save leaves any previous file intact.

    Parameters
    ----------
    path : str or os.PathLike
        Destination, written exactly as given (no ``.npz`` is appended).
    mlp : MLP
        The network; its ``metadata`` must be JSON-serializable (numpy arrays and
        scalars are converted, NaN and infinity are refused).

    Returns
    -------
    pathlib.Path
        ``path``, now holding the complete archive.

    Raises
    ------
    ParameterError
        If the metadata cannot be written as JSON.
    OSError
        If the directory does not exist or is not writable.
    """
    path = Path(path)
    arrays: dict[str, np.ndarray] = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "n_layers": np.array(len(mlp.weights), dtype=np.int64),
        "activation": np.array(mlp.activation, dtype=np.str_),
    }
    for k, (w, b) in enumerate(zip(mlp.weights, mlp.biases, strict=True)):
        arrays[f"W{k}"] = np.asarray(w, dtype=np.float64)
        arrays[f"b{k}"] = np.asarray(b, dtype=np.float64)
    for key in _NORM_KEYS:
        arrays[key] = np.asarray(getattr(mlp, key), dtype=np.float64)
    arrays["metadata_json"] = _encode_metadata(mlp.metadata)

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    return path


OUTPUT_SCALINGS = ("relative", "absolute")
"""A net's metadata ``output_scaling`` (absent: absolute; `nnwarp.nn.warp.relative_outputs`)."""

NET_ARRAY_NAMES = re.compile(
    r"format_version|n_layers|activation|metadata_json|x_mean|x_std|y_mean|y_std|[Wb]\d{1,4}"
)
"""The names of a net file's arrays (`load_net`)."""

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
"""The first bytes of an .npz: a zip archive (with members, or empty), as numpy tells."""
_NPY_MAGIC = b"\x93NUMPY"
"""The first bytes of a single .npy array."""


def _reason(exc: BaseException) -> str:
    """What numpy or zipfile said, without numpy's advice to unpickle the file."""
    text = str(exc)
    if "pickle" in text:
        return "numpy does not recognize it as an archive"
    return text or type(exc).__name__


MAX_ARCHIVE_BYTES = 1 << 28
"""The most bytes the arrays of a net file or checkpoint may take, unpacked (256 MiB; the
shipped nets take a few kB): a small tampered archive unpacked 1.6 GiB before its names
were read."""


def read_arrays(
    path: Path, what: str = "network file", names: re.Pattern[str] | None = None
) -> dict[str, np.ndarray]:
    """Read every array of the ``.npz`` archive at ``path``, never unpickling.

    ``what`` names the file in the messages (``"network file"``, ``"checkpoint"``);
    ``names``, where given, is what every array's name must match (``fullmatch``). Both
    the names and the unpacked size (`MAX_ARCHIVE_BYTES`) are checked from the archive's
    index before any array is unpacked.

    Raises
    ------
    NetFileError
        On any failure: missing, not a zip archive, a single ``.npy``, an object array,
        a corrupt member, an array of another name, an archive too large unpacked.
    """
    if not path.exists():
        raise NetFileError(path, f"no such {what}")
    if not path.is_file():
        raise NetFileError(path, "not a regular file")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(len(_NPY_MAGIC))
    except OSError as exc:
        raise NetFileError(path, f"cannot read the {what} ({exc.strerror or exc})") from exc
    if magic.startswith(_NPY_MAGIC):
        raise NetFileError(path, f"holds a single .npy array, not an .npz {what}")
    if not magic.startswith(_ZIP_MAGIC):  # numpy would try to unpickle it: never
        why = "it is empty" if not magic else "it is not a zip archive"
        raise NetFileError(path, f"not a valid .npz {what} ({why})")
    try:
        archive = np.load(path, allow_pickle=False)
    except (*ARCHIVE_ERRORS, ValueError) as exc:
        raise NetFileError(path, f"not a valid .npz {what} ({_reason(exc)})") from exc
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise NetFileError(path, f"holds a single .npy array, not an .npz {what}")
    arrays: dict[str, np.ndarray] = {}
    with archive:
        if names is not None:
            unexpected = sorted(k for k in archive.files if not names.fullmatch(k))
            if unexpected:
                shown = unexpected[:5] + (["..."] if len(unexpected) > 5 else [])
                raise NetFileError(path, f"unexpected arrays {shown}; not an nnwarp {what}")
        size = sum(info.file_size for info in archive.zip.infolist())
        if size > MAX_ARCHIVE_BYTES:
            raise NetFileError(
                path,
                f"its arrays take {size / 2**20:.0f} MiB unpacked, more than the"
                f" {MAX_ARCHIVE_BYTES / 2**20:.0f} MiB an nnwarp {what} may; not read",
            )
        for key in archive.files:
            try:
                arrays[key] = archive[key]
            except ValueError as exc:
                if "allow_pickle" in str(exc):
                    raise NetFileError(
                        path,
                        f"array {key!r} holds Python objects (object dtype); nnwarp does "
                        "not unpickle files",
                    ) from exc
                raise NetFileError(path, f"array {key!r} is corrupt ({exc})") from exc
            except (*ARCHIVE_ERRORS, KeyError, MemoryError) as exc:
                raise NetFileError(path, f"array {key!r} is corrupt ({exc})") from exc
    return arrays


def _int_scalar(path: Path, arrays: dict[str, np.ndarray], key: str) -> int:
    arr = arrays[key]
    if arr.shape != () or arr.dtype.kind not in "iu":
        raise NetFileError(path, f"{key!r} must be an integer scalar, got {arr.dtype} {arr.shape}")
    return int(arr)


def _float_array(path: Path, arrays: dict[str, np.ndarray], key: str, ndim: int) -> np.ndarray:
    arr = arrays[key]
    if arr.dtype.kind != "f":
        raise NetFileError(path, f"array {key!r} must be floating point, got dtype {arr.dtype}")
    if arr.ndim != ndim:
        raise NetFileError(path, f"array {key!r} must be {ndim}-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NetFileError(path, f"array {key!r} holds non-finite values (nan or inf)")
    return arr.astype(np.float64, copy=False)


def _decode_metadata(path: Path, arr: np.ndarray) -> dict[str, Any]:
    if arr.dtype != np.uint8 or arr.ndim != 1:
        raise NetFileError(
            path, f"'metadata_json' must be a 1-D uint8 array, got {arr.dtype} {arr.shape}"
        )
    try:
        metadata = json.loads(arr.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise NetFileError(path, f"'metadata_json' is not valid UTF-8 JSON ({exc})") from exc
    if not isinstance(metadata, dict):
        raise NetFileError(
            path, f"'metadata_json' must hold a JSON object, got {type(metadata).__name__}"
        )
    return metadata


def load_net(
    path: str | os.PathLike[str],
    *,
    expect_material: str | None = None,
    require_metadata: bool = False,
) -> MLP:
    """Read and validate a network written by :func:`save_net`.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.npz`` file.
    expect_material : str, optional
        If given, the file's ``metadata["material"]`` must equal it (e.g.
        ``"neo-hookean"``); a net trained for another material is refused.
    require_metadata : bool
        If True, every key of :data:`METADATA_KEYS` must be in the metadata.

    Returns
    -------
    MLP
        The network, with its metadata.

    Raises
    ------
    NetFileError
        Naming ``path``, if the file is missing, is not a readable ``.npz`` archive,
        holds object arrays, lacks or has unexpected keys, has an unsupported format
        version, has layer shapes that do not chain, holds non-finite values, has
        metadata that is not a JSON object or disagrees with the arrays, or is for
        another material than ``expect_material``.
    """
    path = Path(path)
    arrays = read_arrays(path, names=NET_ARRAY_NAMES)

    for key in ("format_version", "n_layers"):
        if key not in arrays:
            raise NetFileError(path, f"missing array {key!r}; not an nnwarp network file")
    version = _int_scalar(path, arrays, "format_version")
    if version != FORMAT_VERSION:
        raise NetFileError(
            path, f"format_version {version} is not supported (this nnwarp reads {FORMAT_VERSION})"
        )
    n_layers = _int_scalar(path, arrays, "n_layers")
    if n_layers < 1:
        raise NetFileError(path, f"n_layers must be at least 1, got {n_layers}")
    held = sum(1 for key in arrays if key.startswith("W"))
    if n_layers > held:  # (n_layers = 1e7 listed 2e7 names: 78 s and 3 GiB)
        shown = range(held, min(n_layers, held + 2))
        missing = sorted(f"{p}{k}" for k in shown for p in "Wb" if f"{p}{k}" not in arrays)
        more = ", ..." if n_layers > held + 2 else ""
        raise NetFileError(
            path,
            f"missing arrays {missing}{more} (n_layers = {n_layers}; the file holds {held}"
            " weight arrays)",
        )

    layer_keys = [f"{p}{k}" for k in range(n_layers) for p in ("W", "b")]
    expected = {"format_version", "n_layers", "activation", "metadata_json", *_NORM_KEYS}
    expected.update(layer_keys)
    missing = sorted(expected - arrays.keys())
    if missing:
        raise NetFileError(path, f"missing arrays {missing} (n_layers = {n_layers})")
    unexpected = sorted(arrays.keys() - expected)
    if unexpected:
        raise NetFileError(path, f"unexpected arrays {unexpected} (n_layers = {n_layers})")

    act = arrays["activation"]
    if act.dtype.kind != "U" or act.shape != ():
        raise NetFileError(path, f"'activation' must be a string, got {act.dtype} {act.shape}")
    activation = str(act)

    weights = tuple(_float_array(path, arrays, f"W{k}", 2) for k in range(n_layers))
    biases = tuple(_float_array(path, arrays, f"b{k}", 1) for k in range(n_layers))
    norms = {key: _float_array(path, arrays, key, 1) for key in _NORM_KEYS}
    metadata = _decode_metadata(path, arrays["metadata_json"])

    try:
        mlp = MLP(weights=weights, biases=biases, activation=activation, metadata=metadata, **norms)
    except ParameterError as exc:
        raise NetFileError(path, str(exc)) from exc

    if "activation" in metadata and metadata["activation"] != activation:
        raise NetFileError(
            path,
            f"metadata says activation {metadata['activation']!r} but the file holds "
            f"{activation!r}",
        )
    if "hidden" in metadata and metadata["hidden"] != list(mlp.hidden):
        raise NetFileError(
            path,
            f"metadata says hidden layers {metadata['hidden']} but the weights have "
            f"{list(mlp.hidden)}",
        )
    try:
        coverage(metadata, mlp.n_inputs)
    except ParameterError as exc:
        raise NetFileError(path, str(exc)) from None
    scaling = metadata.get("output_scaling", "absolute")
    if scaling not in OUTPUT_SCALINGS:  # ("Relative" was taken as absolute: outputs off
        # by the scale factor)
        raise NetFileError(
            path,
            f"metadata output_scaling is {scaling!r}; expected one of {', '.join(OUTPUT_SCALINGS)}",
        )
    if require_metadata:
        absent = [key for key in METADATA_KEYS if key not in metadata]
        if absent:
            raise NetFileError(path, f"metadata lacks keys {absent}")
    if expect_material is not None:
        material = metadata.get("material")
        if material is None:
            raise NetFileError(
                path, f"metadata names no material; expected a net for {expect_material!r}"
            )
        # one name for a material ("corot" is "corotational": it was refused as another)
        if canonical_material(str(material)) != canonical_material(expect_material):
            raise NetFileError(
                path,
                f"network is for material {material!r}, not {expect_material!r}",
            )
    return mlp


def coverage(metadata: dict[str, Any], n_inputs: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(feature_min, feature_max), each (n_inputs,), the range of the inputs a net was
    trained on (its metadata's; the coverage guard clamps to it), or None when the
    metadata has neither.

    Raises
    ------
    ParameterError
        When only one is there, or they are not n_inputs finite numbers each with
        min <= max (a malformed one loaded, then failed in numpy naming no key).
    """
    has = [k in metadata for k in ("feature_min", "feature_max")]
    if not any(has):
        return None
    if not all(has):
        return _bad_coverage("it has one of feature_min and feature_max only")
    try:
        lo = np.asarray(metadata["feature_min"], dtype=np.float64)
        hi = np.asarray(metadata["feature_max"], dtype=np.float64)
    except (TypeError, ValueError):
        return _bad_coverage("they are not lists of numbers")
    if lo.shape != (n_inputs,) or hi.shape != (n_inputs,):
        return _bad_coverage(f"they have shapes {lo.shape} and {hi.shape}, not ({n_inputs},)")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or np.any(lo > hi):
        return _bad_coverage("they are not finite with feature_min <= feature_max")
    declared = metadata.get("poisson_range")
    if n_inputs == len(FEATURE_NAMES) and _pair(declared):
        # Poisson's ratio was drawn from this range: its column is the range, not the
        # fields' draws (0.45, the shipped nets' top, read as outside 0.44873 at every node)
        k = FEATURE_NAMES.index("poisson")
        lo[k], hi[k] = min(lo[k], float(declared[0])), max(hi[k], float(declared[1]))
    return lo, hi


def _pair(value: object) -> bool:
    """Whether ``value`` is two finite numbers in increasing order (a declared range)."""
    try:
        pair = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return pair.shape == (2,) and bool(np.isfinite(pair).all()) and pair[0] <= pair[1]


def _bad_coverage(why: str) -> None:
    raise ParameterError(
        f"the net's metadata feature_min / feature_max (the inputs' training range): {why}"
    )
