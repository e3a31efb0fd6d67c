"""URDF models shipped with sb3-cher (installed as ``sb3_cher.urdf``)."""

from importlib.resources import files
from pathlib import Path


def urdf_path(name: str) -> str:
    """Return the file-system path of a shipped URDF, e.g. ``urdf_path("dual_ur5_space_robot.urdf")``.

    :param name: file name of the URDF inside the package.
    :raises FileNotFoundError: when no such file is shipped.
    """
    path = Path(str(files(__name__).joinpath(name)))
    if not path.is_file():
        shipped = sorted(p.name for p in Path(str(files(__name__))).glob("*.urdf"))
        raise FileNotFoundError(f"no URDF named {name!r} is shipped; available: {shipped}")
    return str(path)
