"""download_akit and its CLI against a local HTTP server that mimics raw.githubusercontent.com; the data discovery."""

from __future__ import annotations

import contextlib
import functools
import http.server
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import find_akit

from dvl_deeponet.data.download import download_akit, main
from dvl_deeponet.data.manifest import RELEASES
from dvl_deeponet.errors import DataError

FILES = ["DVL_trajectory4.csv", "GT_trajectory4.csv", "IMU_trajectory4.csv"]


class QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # keep the test output clean
        pass


@contextlib.contextmanager
def serving(site: Path):
    """A local HTTP server of the files below site, in a thread; yields its base URL."""
    server = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(QuietHandler, directory=str(site))
    )
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


@pytest.fixture
def served(akit_root, tmp_path):
    """(base_url, folder of Trajectory4 on the server) for the original release."""
    site = tmp_path / "site"
    folder = site / RELEASES["original"] / "Data" / "Trajectory4"
    folder.mkdir(parents=True)
    for name in FILES:
        shutil.copyfile(akit_root / "Trajectory4" / name, folder / name)  # copyfile: writable, unlike the source
    with serving(site) as base_url:
        yield base_url, folder


@pytest.fixture
def served_release(akit_root, tmp_path):
    """base_url of a server holding the whole original release: the local copy, linked, not copied."""
    site = tmp_path / "site"
    (site / RELEASES["original"]).mkdir(parents=True)
    (site / RELEASES["original"] / "Data").symlink_to(akit_root.resolve(), target_is_directory=True)
    with serving(site) as base_url:
        yield base_url


def closed_port_url() -> str:
    """A URL on a port that nobody listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"http://127.0.0.1:{port}"


def test_download_yields_identical_files(served, akit_root, tmp_path, capsys):
    base_url, _ = served
    root = download_akit(tmp_path / "akit", base_url=base_url, trajectories=[4])
    assert root == tmp_path / "akit"
    assert sorted(p.name for p in (root / "Trajectory4").iterdir()) == FILES
    for name in FILES:
        assert (root / "Trajectory4" / name).read_bytes() == (akit_root / "Trajectory4" / name).read_bytes()
    lines = capsys.readouterr().err.splitlines()
    assert lines == [
        "[1/3] Trajectory4/DVL_trajectory4.csv  32 kB ok",
        "[2/3] Trajectory4/GT_trajectory4.csv  63 kB ok",
        "[3/3] Trajectory4/IMU_trajectory4.csv  3.5 MB ok",
    ]
    assert not list(tmp_path.glob("akit.partial-*"))


def test_existing_files_are_not_fetched_again(served, tmp_path, capsys):
    base_url, _ = served
    root = download_akit(tmp_path / "akit", base_url=base_url, trajectories=[4], progress=False)
    # Everything is present, so no request is made: an unreachable server does not matter.
    assert download_akit(root, base_url=closed_port_url(), trajectories=[4]) == root
    assert capsys.readouterr().err == ""


def test_tampered_file_is_refused(served, tmp_path):
    base_url, folder = served
    imu = folder / "IMU_trajectory4.csv"
    data = bytearray(imu.read_bytes())
    data[1000] = ord("7") if data[1000] != ord("7") else ord("8")
    imu.write_bytes(bytes(data))
    root = tmp_path / "akit"
    with pytest.raises(DataError, match=r"blob id mismatch .*IMU_trajectory4\.csv") as err:
        download_akit(root, base_url=base_url, trajectories=[4], progress=False)
    assert "99b91c4137c1e92c3baa530cbca05247ccd35a03" in str(err.value)  # the expected blob id
    # All or nothing: the two good files fetched before the bad one are not in root either.
    assert not root.exists()
    assert not list(tmp_path.glob("akit.partial-*"))


def test_closed_port_fails_quickly_naming_the_url(tmp_path):
    base_url = closed_port_url()
    start = time.monotonic()
    with pytest.raises(DataError) as err:
        download_akit(tmp_path / "akit", base_url=base_url, trajectories=[4], timeout=5, progress=False)
    assert time.monotonic() - start < 5
    message = str(err.value)
    assert f"{base_url}/{RELEASES['original']}/Data/Trajectory4/DVL_trajectory4.csv" in message
    assert "DVL_DEEPONET_DATA" in message
    assert not list(tmp_path.glob("akit.partial-*"))


def test_unknown_release(tmp_path):
    with pytest.raises(DataError, match=r"unknown A-KIT release 'v2'.*original, corrected"):
        download_akit(tmp_path / "akit", release="v2")


def test_cli_takes_key_value_arguments(served_release, tmp_path, capsys):
    root = tmp_path / "akit"
    assert main([f"root={root}", "release=original", f"base_url={served_release}"]) == 0
    assert sorted(p.name for p in root.iterdir()) == sorted(f"Trajectory{i}" for i in range(1, 14))
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "[ 1/39] Trajectory1/DVL_trajectory1.csv  32 kB ok"
    assert err[-1] == f"A-KIT original release complete in {root}"


def test_cli_exits_2_naming_the_release(tmp_path, capsys):
    assert main([f"root={tmp_path / 'akit'}", "release=v2"]) == 2
    err = capsys.readouterr().err
    assert err == "error: release=v2: unknown A-KIT release; expected one of original, corrected\n"
    assert not (tmp_path / "akit").exists()


@pytest.mark.parametrize("arg", ["--root", "root", "url=x"])
def test_cli_refuses_other_arguments_naming_them(arg, capsys):
    assert main([arg]) == 2
    assert capsys.readouterr().err == f"error: {arg!r}: expected key=value with key one of root, release, base_url\n"


def test_cli_network_error_is_one_line(tmp_path, capsys):
    assert main([f"root={tmp_path / 'akit'}", f"base_url={closed_port_url()}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: could not download http://127.0.0.1:") and err.count("\n") == 1


def test_cli_help_prints_the_usage(capsys):
    assert main(["--help"]) == 0
    assert "python -m dvl_deeponet.data.download [root=DIR] [release=original|corrected]" in capsys.readouterr().out


def test_cli_runs_as_module_and_script(tmp_path):
    """`python -m` and the installed `dvl-download` script: the same exit status and message."""
    script = Path(sys.executable).with_name("dvl-download")
    for cmd in ([sys.executable, "-m", "dvl_deeponet.data.download"], [str(script)]):
        done = subprocess.run([*cmd, f"root={tmp_path / 'akit'}", "release=v2"], capture_output=True, text=True,
                              timeout=60)
        assert (done.returncode, done.stderr.splitlines()) == (2, ["error: release=v2: unknown A-KIT release; "
                                                                   "expected one of original, corrected"])


def test_explicit_data_variable_without_data_is_an_error(tmp_path):
    """The data discovery of the tests: a set DVL_DEEPONET_DATA is used or refused, never skipped over."""
    with pytest.raises(DataError, match=rf"DVL_DEEPONET_DATA={tmp_path} does not hold the A-KIT data.*not data"):
        find_akit(str(tmp_path), shared=tmp_path, cache=tmp_path)


def test_data_variable_comes_first(akit_root, tmp_path):
    assert find_akit(str(akit_root), shared=tmp_path / "none", cache=tmp_path / "none") == akit_root
    assert find_akit(None, shared=akit_root, cache=tmp_path / "none") == akit_root


def not_akit(kind: str, tmp_path: Path) -> tuple[str, str]:
    """A value of DVL_DEEPONET_DATA that is no A-KIT folder, and what the message must say it is."""
    if kind == "empty":
        return "", ("$DVL_DEEPONET_DATA is set to an empty string, expected the path of an A-KIT folder "
                    "(ROOT/TrajectoryN/*.csv); unset it to use the per-user folder")
    if kind == "file":
        (tmp_path / "akit.zip").write_bytes(b"PK")
        return str(tmp_path / "akit.zip"), f"{tmp_path / 'akit.zip'} ($DVL_DEEPONET_DATA) is a file"
    (tmp_path / "other" / "data").mkdir(parents=True)
    (tmp_path / "other" / "notes.txt").write_text("")
    return str(tmp_path / "other"), (f"data root {tmp_path / 'other'} ($DVL_DEEPONET_DATA) is a folder without "
                                     "A-KIT trajectories: it holds data, notes.txt (expected the A-KIT layout")


@pytest.mark.parametrize("kind", ["file", "folder", "empty"])
def test_a_data_variable_that_is_no_akit_folder_says_what_it_is(tmp_path, monkeypatch, kind):
    """The loader (as a run's data module reads it) and the download: never 'does not exist', never a fallback."""
    from dvl_deeponet.data.datamodule import AkitDataModule

    value, says = not_akit(kind, tmp_path)
    monkeypatch.setenv("DVL_DEEPONET_DATA", value)
    split = {"train": [1], "val": [2], "test": [3]}
    with pytest.raises(DataError, match=re.escape(says)):
        AkitDataModule(split=split, root=value or None, download_base_url=closed_port_url()).setup()
    if kind != "folder":  # a folder that is no A-KIT copy yet is where a download goes
        assert main([f"base_url={closed_port_url()}"]) == 2


def test_the_download_names_a_root_it_cannot_use(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert main([f"root={tmp_path / 'file'}", f"base_url={closed_port_url()}"]) == 2  # before any request
    assert capsys.readouterr().err == (f"error: {tmp_path / 'file'} is a file, expected the folder to download "
                                       "A-KIT into (it holds TrajectoryN/*.csv afterwards)\n")
    assert main([f"root={tmp_path / 'file' / 'akit'}", f"base_url={closed_port_url()}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: cannot download A-KIT into {tmp_path / 'file' / 'akit'}: cannot write in "
                          f"{tmp_path / 'file'} (") and err.count("\n") == 1
