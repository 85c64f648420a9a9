"""Dictionaries by name and from YAML files."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from retrocam.dictionary import load_dictionary, predefined_names
from retrocam.errors import ConfigError


@pytest.mark.parametrize("spec", ["DICT_4X4_50", "dict_4x4_50", "4X4_50"])
def test_predefined_names(spec: str) -> None:
    d = load_dictionary(spec)
    ref = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    assert np.array_equal(d.bytesList, ref.bytesList)


def test_name_list_has_the_documented_spellings() -> None:
    names = predefined_names()
    assert "DICT_4X4_50" in names
    assert "DICT_APRILTAG_36h11" in names
    assert "DICT_APRILTAG_36H11" not in names


def test_yaml_file_round_trip(tmp_path: Path) -> None:
    custom = cv2.aruco.extendDictionary(
        12, 5, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_50), 7
    )
    path = tmp_path / "custom.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    custom.writeDictionary(fs)
    fs.release()
    loaded = load_dictionary(str(path))
    assert loaded.markerSize == 5
    assert np.array_equal(loaded.bytesList, custom.bytesList)
    # Relative file names resolve against the configuration's directory.
    assert load_dictionary("custom.yml", base_dir=tmp_path).markerSize == 5


def test_unknown_name_suggests_near_ones() -> None:
    with pytest.raises(ConfigError, match="did you mean DICT_4X4_50"):
        load_dictionary("DICT_4X4_5O")


def test_unreadable_dictionary_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="dictionary file not found"):
        load_dictionary(str(tmp_path / "missing.yml"))
    bad = tmp_path / "bad.yml"
    bad.write_text("%YAML:1.0\n---\nfoo: 1\n")
    with pytest.raises(ConfigError, match="not an ArUco dictionary"):
        load_dictionary(str(bad))


@pytest.mark.parametrize(
    "text",
    [
        b"%YAML:1.0\nmarkersize: 4\nbytesList: [garbage\n",
        b"just: [1, 2\n",
        b"\x00\x01\x02garbage",
    ],
)
def test_a_garbage_dictionary_file_is_one_line(tmp_path: Path, text: bytes) -> None:
    path = tmp_path / "dict.yml"
    path.write_bytes(text)
    with pytest.raises(ConfigError, match="not an OpenCV FileStorage file"):
        load_dictionary(str(path))
