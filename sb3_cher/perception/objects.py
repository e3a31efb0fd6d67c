"""Object meshes for point-cloud pose estimation.

Three sources, all as :class:`Mesh` (vertices + triangles):

- procedural: :func:`cube_mesh` (the paper's tracked cube) and :func:`satellite_mesh` (a box body with two
  unequal solar panels and an antenna mast, so that it has no rotational symmetry);
- the meshes the ``pybullet`` wheel installs offline (:func:`pybullet_named_meshes`, :func:`random_urdf_mesh`
  for the 1000 procedurally made ``random_urdfs/000-999``);
- a user folder of OBJ/STL/PLY files (:func:`load_mesh_folder`), which understands the YCB layout
  (``<object>/google_16k/textured.obj``, ``<object>/poisson/textured.ply``, ...) and flat folders such as
  ContactDB's (``<object>.ply``), so the paper's datasets can be added.

:class:`ObjectSet` groups meshes with class ids and splits them *by object* into train and test sets.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MESH_SUFFIXES = (".obj", ".stl", ".ply")

# Named pybullet_data meshes that are real, asymmetric enough objects (spheres, tori, planes, terrains
# and cloths are left out: a fully symmetric shape has no defined relative rotation).
PYBULLET_NAMED_MESHES: dict[str, str] = {
    "duck": "duck_vhacd.obj",
    "teddy": "teddy2_VHACD_CHs.obj",
    "bunny": "bunny.obj",
    "lego": "lego/lego.obj",
    "jenga": "jenga/jenga.obj",
    "mug": "urdf/mug.obj",
    "domino": "domino/domino.obj",
    "stone": "stone.obj",
    "table": "table_square/table.obj",
    "finger": "l_finger.stl",
}


@dataclass
class Mesh:
    """A triangle mesh.

    :param name: object name (unique within an :class:`ObjectSet`).
    :param vertices: ``(V, 3)`` float64 vertex positions.
    :param triangles: ``(F, 3)`` int64 vertex indices, counter-clockwise seen from outside.
    :param symmetric: the object has rotational symmetries, so a relative rotation is only defined up to
        them; samplers then keep relative rotations small (``max_relative_angle``).
    :param max_relative_angle: largest relative rotation (radians) that stays unambiguous, or ``None``.
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    symmetric: bool = False
    max_relative_angle: float | None = None
    _cumulative_area: np.ndarray | None = field(default=None, init=False, repr=False)
    _face_normals: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.triangles = np.asarray(self.triangles, dtype=np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.vertices) < 3:
            raise ValueError(f"mesh {self.name!r}: vertices must be (V >= 3, 3), got {self.vertices.shape}")
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3 or len(self.triangles) == 0:
            raise ValueError(f"mesh {self.name!r}: triangles must be (F >= 1, 3), got {self.triangles.shape}")
        if self.triangles.min() < 0 or self.triangles.max() >= len(self.vertices):
            raise ValueError(f"mesh {self.name!r}: triangle indices out of range")
        if not np.all(np.isfinite(self.vertices)):
            raise ValueError(f"mesh {self.name!r}: vertices contain NaN or inf")

    @property
    def corners(self) -> np.ndarray:
        """``(F, 3, 3)`` triangle corner positions."""
        return self.vertices[self.triangles]

    @property
    def face_normals(self) -> np.ndarray:
        """``(F, 3)`` unit face normals (zero for degenerate faces)."""
        if self._face_normals is None:
            corners = self.corners
            cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
            norms = np.linalg.norm(cross, axis=1, keepdims=True)
            self._face_normals = np.divide(cross, norms, out=np.zeros_like(cross), where=norms > 0)
        return self._face_normals

    @property
    def cumulative_area(self) -> np.ndarray:
        """``(F,)`` cumulative triangle areas, for area-weighted sampling."""
        if self._cumulative_area is None:
            corners = self.corners
            cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
            cumulative = np.cumsum(0.5 * np.linalg.norm(cross, axis=1))
            if cumulative[-1] <= 0:
                raise ValueError(f"mesh {self.name!r} has zero surface area")
            self._cumulative_area = cumulative
        return self._cumulative_area

    @property
    def area(self) -> float:
        """Total surface area."""
        return float(self.cumulative_area[-1])

    def normalized(self) -> Mesh:
        """Copy centred on the area-weighted centroid and scaled to unit RMS radius of its surface.

        The paper normalises clouds because object scales differ (Sec. 6.3); the estimator normalises
        every input cloud in the same way (:func:`sb3_cher.perception.sampling.normalize_pair`).
        """
        corners = self.corners
        cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        areas = 0.5 * np.linalg.norm(cross, axis=1)
        centroids = corners.mean(axis=1)
        centre = (areas[:, None] * centroids).sum(0) / areas.sum()
        # E|p - c|^2 over a triangle = |m - c|^2 + (sum_i |v_i - m|^2) / 12 (m the triangle centroid).
        spread = ((corners - centroids[:, None]) ** 2).sum(axis=(1, 2)) / 12.0
        mean_square = (areas * (((centroids - centre) ** 2).sum(1) + spread)).sum() / areas.sum()
        scale = 1.0 / np.sqrt(mean_square)
        return Mesh(
            self.name,
            (self.vertices - centre) * scale,
            self.triangles.copy(),
            symmetric=self.symmetric,
            max_relative_angle=self.max_relative_angle,
        )


def box_mesh(
    half_extents: Sequence[float], centre: Sequence[float] = (0.0, 0.0, 0.0), name: str = "box"
) -> Mesh:
    """An axis-aligned box with outward-facing triangles."""
    hx, hy, hz = (float(v) for v in half_extents)
    if min(hx, hy, hz) <= 0:
        raise ValueError(f"box half extents must be positive, got {half_extents}")
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    vertices = signs * np.array([hx, hy, hz]) + np.asarray(centre, dtype=np.float64)
    # Vertex index = 4 * (x > 0) + 2 * (y > 0) + (z > 0); two triangles per face, counter-clockwise outside.
    triangles = np.array(
        [
            [0, 1, 3], [0, 3, 2],  # -x
            [4, 6, 7], [4, 7, 5],  # +x
            [0, 4, 5], [0, 5, 1],  # -y
            [2, 3, 7], [2, 7, 6],  # +y
            [0, 2, 6], [0, 6, 4],  # -z
            [1, 5, 7], [1, 7, 3],  # +z
        ],
        dtype=np.int64,
    )  # fmt: skip
    return Mesh(name, vertices, triangles)


def merge_meshes(parts: Iterable[Mesh], name: str) -> Mesh:
    """Concatenate meshes into one (no boolean union: hidden inner faces are kept)."""
    vertices, triangles, offset = [], [], 0
    for part in parts:
        vertices.append(part.vertices)
        triangles.append(part.triangles + offset)
        offset += len(part.vertices)
    return Mesh(name, np.concatenate(vertices), np.concatenate(triangles))


def cube_mesh(side: float = 1.0, name: str = "cube") -> Mesh:
    """The cube target of the paper's tracking experiment.

    A cube has 24 rotational symmetries; the nearest non-trivial one is a 90 deg turn, so a relative
    rotation is unambiguous only below 45 deg (``max_relative_angle``).
    """
    mesh = box_mesh((side / 2, side / 2, side / 2), name=name)
    mesh.symmetric = True
    mesh.max_relative_angle = np.deg2rad(45.0)
    return mesh


def satellite_mesh(
    body_size: Sequence[float] = (1.0, 0.8, 0.9),
    panel_lengths: Sequence[float] = (1.6, 1.1),
    panel_width: float = 0.5,
    panel_thickness: float = 0.03,
    mast_length: float = 0.45,
    name: str = "satellite",
) -> Mesh:
    """A non-cooperative satellite: box body, two solar panels of unequal length along +-y, and an antenna
    mast on the +x face off-centre, so the shape has no rotational symmetry.

    :param body_size: full body dimensions (x, y, z).
    :param panel_lengths: span of the +y and the -y panel (unequal lengths break the 180 deg symmetry).
    :param panel_width: panel extent along x.
    :param panel_thickness: panel extent along z.
    :param mast_length: antenna mast length along +x.
    """
    bx, by, bz = (float(v) for v in body_size)
    if min(bx, by, bz, panel_width, panel_thickness, mast_length, *panel_lengths) <= 0:
        raise ValueError("satellite dimensions must all be positive")
    body = box_mesh((bx / 2, by / 2, bz / 2), name="body")
    # Short boom between body and each panel so the panels do not touch the body.
    boom = 0.1
    plus = box_mesh(
        (panel_width / 2, panel_lengths[0] / 2, panel_thickness / 2),
        (0.0, by / 2 + boom + panel_lengths[0] / 2, 0.0),
    )
    minus = box_mesh(
        (panel_width / 2, panel_lengths[1] / 2, panel_thickness / 2),
        (0.0, -by / 2 - boom - panel_lengths[1] / 2, 0.0),
    )
    mast_half = 0.04
    mast = box_mesh((mast_length / 2, mast_half, mast_half), (bx / 2 + mast_length / 2, by / 4, bz / 4))
    dish = box_mesh((0.02, 0.15, 0.15), (bx / 2 + mast_length, by / 4, bz / 4))
    return merge_meshes([body, plus, minus, mast, dish], name=name)


def random_satellite_mesh(rng: np.random.Generator, name: str = "satellite") -> Mesh:
    """A :func:`satellite_mesh` with procedurally drawn proportions (every draw a different satellite)."""
    body = rng.uniform(0.6, 1.2, size=3)
    long_panel = rng.uniform(0.9, 2.0)
    short_panel = long_panel * rng.uniform(0.45, 0.8)
    return satellite_mesh(
        body_size=body,
        panel_lengths=(long_panel, short_panel) if rng.random() < 0.5 else (short_panel, long_panel),
        panel_width=rng.uniform(0.3, 0.7) * body[0],
        panel_thickness=rng.uniform(0.02, 0.05),
        mast_length=rng.uniform(0.2, 0.6),
        name=name,
    )


def load_mesh_file(path: str | os.PathLike, name: str | None = None) -> Mesh:
    """Load an OBJ/STL/PLY triangle mesh with open3d (degenerate and duplicated triangles removed).

    :raises ValueError: for an unsupported suffix or a file without triangles.
    """
    import open3d as o3d

    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"unsupported mesh file {path} (use one of {MESH_SUFFIXES})")
    if not path.is_file():
        raise ValueError(f"mesh file {path} does not exist")
    # Only geometry is needed: silence open3d's complaints about missing textures and uv coordinates.
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh = o3d.io.read_triangle_mesh(str(path))
        mesh.remove_duplicated_vertices()
        mesh.remove_degenerate_triangles()
        mesh.remove_unreferenced_vertices()
    vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    if len(triangles) == 0:
        raise ValueError(f"mesh file {path} contains no triangles")
    return Mesh(name or path.stem, vertices, triangles)


def pybullet_data_path() -> Path:
    """Folder of the meshes shipped with the ``pybullet`` wheel."""
    import pybullet_data

    return Path(pybullet_data.getDataPath())


def pybullet_named_meshes(names: Iterable[str] | None = None) -> list[Mesh]:
    """The named objects of ``pybullet_data`` (:data:`PYBULLET_NAMED_MESHES`)."""
    names = list(PYBULLET_NAMED_MESHES) if names is None else list(names)
    unknown = [n for n in names if n not in PYBULLET_NAMED_MESHES]
    if unknown:
        raise ValueError(f"unknown pybullet_data objects {unknown}; known: {sorted(PYBULLET_NAMED_MESHES)}")
    root = pybullet_data_path()
    return [load_mesh_file(root / PYBULLET_NAMED_MESHES[n], name=n) for n in names]


def random_urdf_mesh(index: int) -> Mesh:
    """Mesh ``random_urdfs/NNN/NNN.obj`` of ``pybullet_data`` (``index`` in 0..999)."""
    if not 0 <= int(index) <= 999:
        raise ValueError(f"random_urdfs index must be in 0..999, got {index}")
    tag = f"{int(index):03d}"
    return load_mesh_file(pybullet_data_path() / "random_urdfs" / tag / f"{tag}.obj", name=f"random_{tag}")


# Preferred mesh inside a YCB object folder, best first (google_16k is the cleanest scan).
_YCB_PREFERENCE = ("google_16k", "poisson", "tsdf", "google_64k", "google_512k")


def _pick_mesh(files: list[Path]) -> Path:
    def rank(path: Path) -> tuple[int, int, str]:
        parts = [p.lower() for p in path.parts]
        for order, folder in enumerate(_YCB_PREFERENCE):
            if folder in parts:
                return (order, 0 if path.stem.lower() in ("textured", "nontextured") else 1, str(path))
        return (len(_YCB_PREFERENCE), 0, str(path))

    return min(files, key=rank)


def load_mesh_folder(root: str | os.PathLike, max_objects: int | None = None) -> list[Mesh]:
    """Load a user-supplied mesh dataset, one :class:`Mesh` per object, sorted by name.

    - Files directly in ``root`` (ContactDB-like: ``root/<object>.ply``) are one object each.
    - Each sub-folder (YCB-like: ``root/<object>/google_16k/textured.obj``) is one object; when it holds
      several meshes the preferred one is taken (google_16k, then poisson, tsdf, ...).

    :param root: dataset folder.
    :param max_objects: keep only the first ``max_objects`` objects (by name).
    :raises ValueError: when the folder does not exist or holds no mesh.
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"mesh folder {root} does not exist")
    objects: dict[str, Path] = {}
    for entry in sorted(root.iterdir()):
        if entry.is_file() and entry.suffix.lower() in MESH_SUFFIXES:
            objects.setdefault(entry.stem, entry)
        elif entry.is_dir():
            files = [p for p in entry.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES]
            if files:
                objects[entry.name] = _pick_mesh(files)
    if not objects:
        raise ValueError(f"no {MESH_SUFFIXES} mesh found in {root}")
    names = sorted(objects)[:max_objects]
    return [load_mesh_file(objects[n], name=n) for n in names]


@dataclass
class ObjectSet:
    """Meshes (normalised to unit RMS radius) with class ids, plus an optional procedural satellite class.

    :param meshes: fixed meshes; each is one class.
    :param procedural_satellite: add a class ``"satellite"`` whose every sample is a freshly drawn
        :func:`random_satellite_mesh` (so no two training satellites are the same).
    """

    meshes: list[Mesh]
    procedural_satellite: bool = False

    def __post_init__(self) -> None:
        self.meshes = [m.normalized() for m in self.meshes]
        names = self.class_names
        if len(set(names)) != len(names):
            raise ValueError(f"object names must be unique, got duplicates in {names}")
        if not names:
            raise ValueError("an ObjectSet needs at least one object")

    @property
    def class_names(self) -> list[str]:
        """Class names, index = class id."""
        return [m.name for m in self.meshes] + (["satellite"] if self.procedural_satellite else [])

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    def mesh(self, class_id: int, rng: np.random.Generator) -> Mesh:
        """Mesh of class ``class_id`` (a fresh random satellite for the procedural class)."""
        if class_id < len(self.meshes):
            return self.meshes[class_id]
        if self.procedural_satellite and class_id == len(self.meshes):
            return random_satellite_mesh(rng).normalized()
        raise ValueError(f"class id {class_id} out of range (0..{self.num_classes - 1})")

    def split(self, test_fraction: float, seed: int = 0) -> tuple[ObjectSet, ObjectSet]:
        """Split the fixed meshes *by object* into (train, test); the procedural satellite class goes to
        train (the test set draws its own unseen satellites)."""
        if not 0.0 < test_fraction < 1.0:
            raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
        order = np.random.default_rng(seed).permutation(len(self.meshes))
        n_test = max(1, int(round(test_fraction * len(self.meshes))))
        test = [self.meshes[i] for i in sorted(order[:n_test])]
        train = [self.meshes[i] for i in sorted(order[n_test:])]
        return ObjectSet(train, self.procedural_satellite), ObjectSet(test, False)


def default_object_split(
    n_random_train: int = 100, n_random_test: int = 40, named_test: Sequence[str] = ("bunny", "mug", "stone")
) -> tuple[ObjectSet, ObjectSet]:
    """The train/test split used for the shipped weights (split by object, deterministic).

    Train: the cube, procedural satellites, the named pybullet_data objects not in ``named_test`` and
    ``random_urdfs`` 000..``n_random_train - 1``. Test: ``named_test`` and the last ``n_random_test``
    ``random_urdfs`` (999 downwards), none of which is ever seen in training.
    """
    if n_random_train + n_random_test > 1000:
        raise ValueError("n_random_train + n_random_test must not exceed the 1000 random_urdfs")
    unknown = [n for n in named_test if n not in PYBULLET_NAMED_MESHES]
    if unknown:
        raise ValueError(f"unknown named test objects {unknown}")
    named_train = [n for n in PYBULLET_NAMED_MESHES if n not in named_test]
    train = (
        [cube_mesh()]
        + pybullet_named_meshes(named_train)
        + [random_urdf_mesh(i) for i in range(n_random_train)]
    )
    test = pybullet_named_meshes(named_test) + [random_urdf_mesh(999 - i) for i in range(n_random_test)]
    return ObjectSet(train, procedural_satellite=True), ObjectSet(test)
