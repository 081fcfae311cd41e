"""Outputs: atomic files and folders whose modes honour the umask (also the GIF, the PNGs,
the log and a saved run), nothing half-written after an error, JSON-safe values, and the
refusal of an output folder that cannot be written."""

from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from biped_codegen import outputs
from biped_codegen.outputs import check_output_dir, json_clean, write_atomic, write_folder_atomic

UMASKS = [0o022, 0o077, 0o002]


@pytest.fixture(params=UMASKS, ids=[f"umask-{m:03o}" for m in UMASKS])
def umask(request):
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def leftovers(folder: Path) -> list[str]:
    """Hidden temporaries (``.name.*``) left in ``folder``."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


# -- files -------------------------------------------------------------------------------------
def test_umask_is_read_without_changing_it(umask):
    assert outputs.umask() == umask
    assert outputs.umask() == umask


def test_write_atomic_mode_follows_the_umask(tmp_path, umask):
    path = tmp_path / "sub" / "a.json"
    write_atomic(path, b"{}")
    assert path.read_bytes() == b"{}"
    assert mode(path) == 0o666 & ~umask
    write_atomic(path, b"[1]")  # replacing keeps the usual mode, not mkstemp's 0600
    assert path.read_bytes() == b"[1]" and mode(path) == 0o666 & ~umask
    assert leftovers(path.parent) == []


def test_write_atomic_leaves_the_old_file_on_error(tmp_path, monkeypatch):
    path = tmp_path / "summary.json"
    write_atomic(path, b"old")
    with pytest.raises(TypeError):
        write_atomic(path, "not bytes")  # type: ignore[arg-type]  # fails while writing
    assert path.read_bytes() == b"old" and leftovers(tmp_path) == []

    def fail(*_):
        raise OSError("disk full")

    monkeypatch.setattr(outputs.os, "replace", fail)  # fails at the rename
    with pytest.raises(OSError, match="disk full"):
        write_atomic(path, b"new")
    assert path.read_bytes() == b"old" and leftovers(tmp_path) == []
    with pytest.raises(OSError):
        write_atomic(tmp_path / "never.json", b"x")
    assert not (tmp_path / "never.json").exists() and leftovers(tmp_path) == []


# -- folders -----------------------------------------------------------------------------------
def test_write_folder_atomic_mode_and_kept_files(tmp_path, umask):
    folder = tmp_path / "run"

    def fill(tmp: Path) -> None:
        write_atomic(tmp / "summary.json", b"{}")

    assert write_folder_atomic(folder, fill) == folder
    assert mode(folder) == 0o777 & ~umask
    assert mode(folder / "summary.json") == 0o666 & ~umask
    (folder / "com.png").write_bytes(b"png")  # written by others (figures)
    write_folder_atomic(folder, fill)
    assert sorted(p.name for p in folder.iterdir()) == ["com.png", "summary.json"]
    write_folder_atomic(folder, fill, keep_existing=False)
    assert sorted(p.name for p in folder.iterdir()) == ["summary.json"]
    assert leftovers(tmp_path) == []


def test_write_folder_atomic_keeps_the_old_folder_on_error(tmp_path):
    folder = tmp_path / "run"
    write_folder_atomic(folder, lambda tmp: write_atomic(tmp / "summary.json", b"old"))

    def half(tmp: Path) -> None:
        write_atomic(tmp / "summary.json", b"new")
        raise RuntimeError("the run failed half-way")

    with pytest.raises(RuntimeError, match="half-way"):
        write_folder_atomic(folder, half)
    assert (folder / "summary.json").read_bytes() == b"old"
    assert leftovers(tmp_path) == []
    with pytest.raises(RuntimeError):
        write_folder_atomic(tmp_path / "new", half)
    assert not (tmp_path / "new").exists() and leftovers(tmp_path) == []


# -- what the package writes -----------------------------------------------------------------
@pytest.fixture(scope="module")
def short_plant():
    from biped_codegen.plant import Plant
    from biped_codegen.poses import start_pose

    plant = Plant()
    plant.reset(start_pose(), np.zeros(5), "DSP")
    for _ in range(5):
        plant.step(np.zeros(5))
    return plant


def test_saved_run_log_png_and_gif_are_readable_like_any_file(tmp_path, umask, short_plant):
    """Result.save (folder, summary, scenario, log.npz, log.csv), a PNG and the GIF: 0666 /
    0777 minus the umask (the GIF was 0600)."""
    from matplotlib.figure import Figure

    from biped_codegen.animation import animate
    from biped_codegen.params import default_params
    from biped_codegen.plots import save_figure
    from biped_codegen.results import Result

    sc = SimpleNamespace(raw={"name": "short", "t_max": 0.1})
    folder = Result(sc, {"fell": False, "distance_m": 0.0}, short_plant.log).save(
        tmp_path / "run")
    assert mode(folder) == 0o777 & ~umask
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["log.csv", "log.npz", "scenario.json", "summary.json"]
    for name in names:
        assert mode(folder / name) == 0o666 & ~umask, name
    gif = animate(short_plant.log.arrays(), default_params(), folder / "run.gif", fps=10)
    assert gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    assert mode(gif) == 0o666 & ~umask
    png = save_figure(Figure(figsize=(1, 1)), folder / "x.png")
    assert mode(png) == 0o666 & ~umask
    assert leftovers(folder) == [] and leftovers(tmp_path) == []


# -- JSON ------------------------------------------------------------------------------------
def test_json_clean_makes_plain_json():
    data = {
        "f": np.float64(1.5), "i": np.int64(3), "b": np.bool_(True), "nan": math.nan,
        "inf": -math.inf, "arr": np.array([[1.0, np.nan], [np.inf, 2.0]]),
        "tup": (1, (2.0, np.float32(0.5))), "nested": [{"x": np.float64(np.nan)}],
        "s": "text", "none": None, "int": 7,
    }
    clean = json_clean(data)
    text = json.dumps(clean, allow_nan=False)
    assert json.loads(text) == {
        "f": 1.5, "i": 3, "b": True, "nan": None, "inf": None,
        "arr": [[1.0, None], [None, 2.0]], "tup": [1, [2.0, 0.5]], "nested": [{"x": None}],
        "s": "text", "none": None, "int": 7,
    }
    assert type(clean["i"]) is int and type(clean["f"]) is float and type(clean["b"]) is bool
    assert np.isnan(data["arr"][0, 1])  # the input is not changed


# -- the output folder -----------------------------------------------------------------------
def test_check_output_dir(tmp_path):
    assert check_output_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert check_output_dir(tmp_path) == tmp_path
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="--out: .* exists and is not a folder"):
        check_output_dir(tmp_path / "file")
    with pytest.raises(ValueError, match="--figures: .* is not a folder"):
        check_output_dir(tmp_path / "file" / "below", key="--figures")
    assert not (tmp_path / "a").exists()  # checking makes nothing


def test_check_output_dir_refuses_an_unwritable_place(tmp_path, monkeypatch):
    """Decided by os.access (monkeypatched: the tests may run as root, who writes anywhere)."""
    seen = []

    def no_write(path, how):
        seen.append(Path(path))
        return False

    monkeypatch.setattr(outputs.os, "access", no_write)
    with pytest.raises(ValueError, match=f"--out: {tmp_path} is not writable"):
        check_output_dir(tmp_path / "new" / "out")
    assert seen == [tmp_path]  # the nearest existing parent is what is checked
