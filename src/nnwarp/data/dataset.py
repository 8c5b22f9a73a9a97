"""Training datasets on disk: `.npz` shards (no pickle) and a JSON manifest.

Layout of a dataset folder::

    config.json          the configuration and mesh checksum (written first; checked on resume)
    shard_00000.npz      pairs of a group of force fields
    shard_00000.json     the shard's checksum and counts, and per field its poses and why
                         its ramp ended (``field_poses``, ``field_stops``: "steps", "cap"
                         or "newton"; written after the shard)
    manifest.json        configuration, seeds, versions, fields, splits, shard checksums,
                         and the mesh's checksum and absolute file paths (``mesh_files``)

Every file is written to a temporary name and renamed, so a killed run leaves complete
shards only. The manifest holds nothing that depends on timing or on the order in which
shards finished, so an interrupted and resumed run yields the same manifest as an
uninterrupted one.

Shard arrays: `features` (N,7) float32, `targets` (N,3) float32, `field` (N,) int32
(global field index), `pose` (N,) int32 (pose index within its field), `node` (N,)
int32; per pose: `pose_field`, `pose_index`, `pose_magnitude`, `pose_newton_iterations`.
The split into train / validation / test is by force field, so all poses of one field,
and all nodes of one pose, fall in the same split (neighbouring poses of one ramp are
nearly identical, so splitting by single poses would leak).
"""

from __future__ import annotations

import hashlib
import io
import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from nnwarp.data.fields import DIRECTIONS, check_circular_fraction, check_poisson_range
from nnwarp.data.poses import PoseConfig
from nnwarp.errors import DatasetError, ParameterError
from nnwarp.fem.materials import canonical_material
from nnwarp.files import ARCHIVE_ERRORS, atomic_write_bytes

DATASET_FILES = re.compile(r"shard_\d{5}\.(npz|json)|config\.json|manifest\.json|timing\.json")
"""The files of a dataset folder, which `nnwarp.data.runner` writes (their temporaries,
left by a killed run, are removed by the next: `nnwarp.files.stale_temporaries`) and
nothing else may overwrite (`nnwarp.data.training.train_dataset`'s outputs)."""

FORMAT_VERSION = 1
SHARD_ARRAYS = {
    "features": (np.float32, 2),
    "targets": (np.float32, 2),
    "field": (np.int32, 1),
    "pose": (np.int32, 1),
    "node": (np.int32, 1),
    "pose_field": (np.int32, 1),
    "pose_index": (np.int32, 1),
    "pose_magnitude": (np.float64, 1),
    "pose_newton_iterations": (np.int32, 1),
}
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class GenerationConfig:
    """Everything that determines a dataset (with the mesh itself).

    Parameters
    ----------
    mesh : mesh file, or "beam" for the generated [-3,3] x [-0.5,0.5]^2 box beam.
    anchors : authors' constraint (DOF) file, or a predicate such as "x > 2.9".
    poses : number of poses wanted; fields = ceil(poses / pose.steps), of at most
        pose.steps poses each (fewer when a field's ramp passes the cap or Newton fails,
        see `nnwarp.data.poses`), so a dataset may hold fewer poses.
    pose : per-field ramp and solver settings (material inside).
    poisson_range : Poisson's ratio drawn uniformly in this range per field.
    circular_fraction : fraction of circular force fields.
    directions : "octant" (the paper's quadrant of directions), "sphere", or "tension"
        (within `nnwarp.data.fields.TENSION_CONE` of the direction away from the anchors).
    fields_per_shard : fields in one shard (one parallel task).
    seed : the only source of randomness.
    val_fraction, test_fraction : fractions of fields held out.
    """

    mesh: str = "beam"
    anchors: str = "x > 2.9"
    poses: int = 200
    pose: PoseConfig = field(default_factory=PoseConfig)
    poisson_range: tuple[float, float] = (0.2, 0.45)
    circular_fraction: float = 0.2
    directions: str = "octant"
    fields_per_shard: int = 4
    seed: int = 0
    val_fraction: float = 0.1
    test_fraction: float = 0.1

    def __post_init__(self) -> None:
        if self.directions not in DIRECTIONS:
            raise ParameterError(
                f"directions must be one of {', '.join(DIRECTIONS)}, got {self.directions!r}"
            )
        if self.poses < 1:
            raise ParameterError(f"poses must be >= 1, got {self.poses}")
        if self.fields_per_shard < 1:
            raise ParameterError("fields_per_shard must be >= 1")
        if not (0 <= self.val_fraction < 1 and 0 <= self.test_fraction < 1) or (
            self.val_fraction + self.test_fraction >= 1
        ):
            raise ParameterError("val_fraction + test_fraction must be in [0, 1)")
        seed = self.seed
        if (
            isinstance(seed, bool)
            or not isinstance(seed, int | np.integer)
            or not 0 <= seed < 2**63
        ):
            raise ParameterError(f"seed must be >= 0 and an integer below 2**63, got {seed!r}")
        object.__setattr__(self, "seed", int(seed))  # a numpy integer broke json.dumps
        check_poisson_range(self.poisson_range)
        check_circular_fraction(self.circular_fraction)

    @property
    def n_fields(self) -> int:
        return -(-self.poses // self.pose.steps)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["pose"] = self.pose.as_dict()
        d["poisson_range"] = list(self.poisson_range)
        return d

    @staticmethod
    def from_dict(d: dict) -> GenerationConfig:
        d = dict(d)
        d["pose"] = PoseConfig(**d["pose"])
        d["poisson_range"] = tuple(d["poisson_range"])
        return GenerationConfig(**d)


def canonical_json(obj: object) -> bytes:
    """Deterministic JSON bytes (sorted keys, fixed separators, trailing newline)."""
    return (json.dumps(obj, sort_keys=True, indent=1) + "\n").encode()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def split_fields(n_fields: int, seed: int, val: float, test: float) -> dict[str, list[int]]:
    """Assign whole fields to train / val / test, deterministically for a seed.

    A split with a positive fraction is never empty while fields are left for training:
    with 2 fields, one trains and one validates (no test split); with 3 or more, each
    split has at least one. A single field only trains (`generate_dataset` warns).
    """
    order = np.random.default_rng([seed, 1]).permutation(n_fields)
    n_val = int(round(val * n_fields))
    n_test = int(round(test * n_fields))
    if n_fields >= 3:
        n_val = max(n_val, 1) if val > 0 else 0
        n_test = max(n_test, 1) if test > 0 else 0
        if n_val + n_test > n_fields - 1:  # at least one field trains (test gives first)
            n_test = max(n_fields - 1 - n_val, 1 if test > 0 else 0)
            n_val = min(n_val, n_fields - 1 - n_test)
    elif n_fields == 2:
        n_val, n_test = (1 if val > 0 else 0), (1 if test > 0 and val == 0 else 0)
    return {
        "val": sorted(int(i) for i in order[:n_val]),
        "test": sorted(int(i) for i in order[n_val : n_val + n_test]),
        "train": sorted(int(i) for i in order[n_val + n_test :]),
    }


def encode_shard(arrays: dict[str, np.ndarray]) -> bytes:
    """The shard's `.npz` bytes (uncompressed, deterministic for equal arrays)."""
    checked = {}
    for name, (dtype, ndim) in SHARD_ARRAYS.items():
        if name not in arrays:
            raise DatasetError(f"shard lacks array {name!r}")
        a = np.ascontiguousarray(arrays[name], dtype=dtype)
        if a.ndim != ndim:
            raise DatasetError(f"shard array {name!r} has {a.ndim} dimensions, expected {ndim}")
        checked[name] = a
    buf = io.BytesIO()
    np.savez(buf, **checked)
    return _normalize_zip_times(buf.getvalue())


def _normalize_zip_times(data: bytes) -> bytes:
    """Rewrite a zip with fixed member timestamps so equal arrays give equal bytes."""
    import zipfile

    src = zipfile.ZipFile(io.BytesIO(data))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            fixed = zipfile.ZipInfo(info.filename, date_time=(1980, 1, 1, 0, 0, 0))
            dst.writestr(fixed, src.read(info.filename))
    return out.getvalue()


def read_shard(path: Path) -> dict[str, np.ndarray]:
    """Load and validate one shard; never unpickles."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read shard ({exc})") from None
    if magic not in (b"PK\x03\x04", b"PK\x05\x06"):  # numpy would try to unpickle it
        raise DatasetError(f"{path}: not a valid .npz shard (not a zip archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except ValueError as exc:
        raise DatasetError(f"{path}: shard holds object arrays or is malformed ({exc})") from None
    except (*ARCHIVE_ERRORS, KeyError) as exc:
        raise DatasetError(f"{path}: corrupt shard ({type(exc).__name__}: {exc})") from None
    for name, (dtype, ndim) in SHARD_ARRAYS.items():
        if name not in arrays:
            raise DatasetError(f"{path}: shard lacks array {name!r}")
        if arrays[name].ndim != ndim:
            raise DatasetError(f"{path}: array {name!r} has the wrong number of dimensions")
        if arrays[name].dtype.kind != np.dtype(dtype).kind:
            raise DatasetError(
                f"{path}: array {name!r} has dtype {arrays[name].dtype}, expected {np.dtype(dtype)}"
            )
    n = len(arrays["features"])
    if arrays["features"].shape != (n, 7) or arrays["targets"].shape != (n, 3):
        raise DatasetError(f"{path}: features must be (N,7) and targets (N,3)")
    if any(len(arrays[k]) != n for k in ("field", "pose", "node")):
        raise DatasetError(f"{path}: per-pair arrays have different lengths")
    if not (np.isfinite(arrays["features"]).all() and np.isfinite(arrays["targets"]).all()):
        raise DatasetError(f"{path}: non-finite features or targets")
    return arrays


MANIFEST_KEYS = {
    "config": dict,
    "fields": list,
    "mesh": dict,
    "shards": list,
    "splits": dict,
    "totals": dict,
}
"""The JSON types of a manifest's parts (`Dataset` reads them). "config" and "mesh" must
be there (the mesh and anchors are found from them); a part that is missing is refused
where it is read (`Dataset.part`)."""


def _check_manifest(path: Path, manifest: dict) -> None:
    """Raise DatasetError naming ``path`` unless the manifest's parts have the types and
    shapes `Dataset` reads (a damaged or foreign one gave a KeyError or AttributeError)."""
    for key, kind in MANIFEST_KEYS.items():
        if key not in manifest and key not in ("config", "mesh"):
            continue
        if not isinstance(manifest.get(key), kind):
            what = "missing" if key not in manifest else f"a {type(manifest[key]).__name__}"
            raise DatasetError(
                f"{path}: its {key!r} is {what}, not a JSON {kind.__name__}: a damaged"
                " manifest, or not an nnwarp dataset's"
            )
    if not isinstance(manifest["config"].get("pose"), dict):
        raise DatasetError(f"{path}: its config has no 'pose' object: a damaged manifest")
    for split, ids in manifest.get("splits", {}).items():
        if not isinstance(ids, list) or not all(isinstance(i, int) for i in ids):
            raise DatasetError(f"{path}: its {split!r} split is not a list of field numbers")
    for k, entry in enumerate(manifest.get("shards", [])):
        if not (isinstance(entry, dict) and {"file", "sha256"} <= set(entry)):
            raise DatasetError(f"{path}: shard entry #{k + 1} lacks 'file' or 'sha256'")


class Dataset:
    """A generated dataset folder, validated against its manifest.

    Parameters
    ----------
    folder : the dataset folder (holding manifest.json).
    verify : check every shard's sha256 against the manifest on first use.
    """

    def __init__(self, folder: Path | str, verify: bool = True) -> None:
        self.folder = Path(folder)
        path = self.folder / "manifest.json"
        if not self.folder.exists():
            raise DatasetError(f"{self.folder}: no such dataset folder (it does not exist)")
        if not self.folder.is_dir():
            raise DatasetError(
                f"{self.folder}: not a folder; a dataset is a folder holding manifest.json"
                " (made by nnwarp data generate)"
            )
        if not path.is_file():
            raise DatasetError(f"{self.folder}: no manifest.json (generation not finished?)")
        raw = path.read_bytes()
        try:
            self.manifest = json.loads(raw)
        except ValueError as exc:  # bad JSON, or bytes that are not UTF-8
            raise DatasetError(f"{path}: not valid JSON ({exc})") from None
        if not isinstance(self.manifest, dict):
            raise DatasetError(f"{path}: not a dataset manifest (a JSON object)")
        if self.manifest.get("format_version") != FORMAT_VERSION:
            raise DatasetError(f"{path}: unsupported format_version")
        _check_manifest(path, self.manifest)
        self.checksum = sha256_bytes(raw)
        self.verify = verify
        self._cache: dict[str, dict[str, np.ndarray]] = {}
        self._config = self._read_config(path)

    def _read_config(self, path: Path) -> GenerationConfig:
        """The manifest's generation configuration, or DatasetError naming the file."""
        try:
            return GenerationConfig.from_dict(self.manifest["config"])
        except (TypeError, KeyError, ValueError) as exc:  # a newer nnwarp's, or damaged
            raise DatasetError(
                f"{path}: its configuration is not one this nnwarp reads ({exc}); a dataset"
                " of another nnwarp version, or a damaged manifest"
            ) from None

    @property
    def config(self) -> GenerationConfig:
        return self._config

    def part(self, key: str) -> object:
        """The manifest's part ``key`` (a `MANIFEST_KEYS` name), or DatasetError naming
        the file where it lacks it (a damaged manifest)."""
        if key not in self.manifest:
            raise DatasetError(
                f"{self.folder / 'manifest.json'}: it has no {key!r}: a damaged manifest"
            )
        return self.manifest[key]

    @property
    def material(self) -> str:
        """The poses' material, by its one name (`canonical_material`: a dataset written
        with an alias reads as the rest)."""
        return canonical_material(self.manifest["config"]["pose"]["material"])

    def shard(self, name: str) -> dict[str, np.ndarray]:
        if name not in self._cache:
            entry = next((s for s in self.part("shards") if s["file"] == name), None)
            if entry is None:
                raise DatasetError(f"{self.folder}: manifest lists no shard {name!r}")
            path = self.folder / name
            if not path.is_file():
                raise DatasetError(f"{path}: shard listed in the manifest is missing")
            if self.verify and sha256_file(path) != entry["sha256"]:
                raise DatasetError(f"{path}: checksum differs from the manifest (corrupt shard)")
            self._cache[name] = read_shard(path)
        return self._cache[name]

    def arrays(self, split: str = "train") -> tuple[np.ndarray, np.ndarray]:
        """(features (N,7), targets (N,3)) of one split, as float64."""
        if split not in SPLITS:
            raise DatasetError(f"unknown split {split!r}; choose from {SPLITS}")
        splits = self.part("splits")
        if split not in splits:
            raise DatasetError(f"{self.folder / 'manifest.json'}: it lists no {split!r} split")
        fields = np.asarray(splits[split], dtype=np.int64)
        xs, ys = [], []
        for entry in self.part("shards"):
            s = self.shard(entry["file"])
            keep = np.isin(s["field"], fields)
            xs.append(s["features"][keep])
            ys.append(s["targets"][keep])
        if not xs:
            return np.zeros((0, 7)), np.zeros((0, 3))
        return np.concatenate(xs).astype(np.float64), np.concatenate(ys).astype(np.float64)


def write_json_atomic(path: Path, obj: object) -> None:
    atomic_write_bytes(Path(path), canonical_json(obj))
