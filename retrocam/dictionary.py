"""ArUco dictionaries by predefined name or from an OpenCV dictionary YAML file."""

from __future__ import annotations

import difflib
from pathlib import Path

import cv2

from .errors import ConfigError


def predefined_names() -> list[str]:
    """Names of the dictionaries OpenCV ships (``DICT_4X4_50``, ..., ``DICT_APRILTAG_36h11``)."""
    names: dict[str, str] = {}
    for n in dir(cv2.aruco):
        # OpenCV exports DICT_APRILTAG_36h11 and DICT_APRILTAG_36H11; list the documented spelling.
        if n.startswith("DICT_") and (n.upper() not in names or any(c.islower() for c in n)):
            names[n.upper()] = n
    return sorted(names.values())


def load_dictionary(spec: str, base_dir: Path | None = None) -> cv2.aruco.Dictionary:
    """The dictionary named ``spec``, or stored in the OpenCV YAML file ``spec``.

    Names are OpenCV's (``DICT_4X4_50``), case-insensitive, the ``DICT_`` prefix optional.

    Raises:
        ConfigError: neither a known name nor a readable dictionary file.
    """
    key = spec.strip()
    lookup = {n.upper(): n for n in dir(cv2.aruco) if n.startswith("DICT_")}
    name = lookup.get(key.upper()) or lookup.get(f"DICT_{key.upper()}")
    if name is not None:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    path = Path(key).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    if path.suffix.lower() in {".yml", ".yaml", ".json", ".xml"} or path.exists():
        return _load_file(path)
    near = difflib.get_close_matches(key.upper(), list(lookup), n=3)
    hint = (
        f"; did you mean {', '.join(near)}?" if near else "; see `retrocam detect --help` for names"
    )
    msg = f"unknown ArUco dictionary {spec!r}{hint}"
    raise ConfigError(msg)


def _load_file(path: Path) -> cv2.aruco.Dictionary:
    if not path.is_file():
        msg = f"{path}: dictionary file not found"
        raise ConfigError(msg)
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (SystemError, cv2.error):  # OpenCV's parser on a file that is not its YAML
        msg = f"{path}: not an OpenCV FileStorage file (OpenCV cannot parse it)"
        raise ConfigError(msg) from None
    try:
        if not fs.isOpened():
            msg = f"{path}: not an OpenCV FileStorage file"
            raise ConfigError(msg)
        dictionary = cv2.aruco.Dictionary()
        try:
            ok = dictionary.readDictionary(fs.root())
        except cv2.error:
            ok = False
        if not ok or dictionary.bytesList is None or len(dictionary.bytesList) == 0:
            msg = f"{path}: not an ArUco dictionary (needs nmarkers, markersize, marker_0, ...)"
            raise ConfigError(msg)
        return dictionary
    finally:
        fs.release()
