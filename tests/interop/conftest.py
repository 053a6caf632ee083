"""Build the C++ OpenIGTLink reference programs once per test session (cmake, ~2 s).

The programs link against the OpenIGTLink reference library of Debian's
``libopenigtlink-dev`` package. When it (or cmake / g++) is missing the tests FAIL, not
skip: the interoperability check is a requirement, and CI installs the packages.
"""

from __future__ import annotations

import queue
import shutil
import subprocess
import threading
from pathlib import Path

import pytest

HERE = Path(__file__).parent
INSTALL_HINT = (
    "install the OpenIGTLink reference library and a C++ toolchain: "
    "apt-get install -y libopenigtlink-dev openigtlink-examples cmake g++ make"
)


@pytest.fixture(scope="session")
def igtl_programs(tmp_path_factory) -> dict[str, Path]:
    """Paths of the built ``igtl_receiver`` and ``igtl_tracker_server`` executables."""
    for tool in ("cmake", "make", "g++"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} not found; {INSTALL_HINT}")
    if not Path("/usr/include/openigtlink/igtlMessageBase.h").exists() and not list(
        Path("/usr").glob("lib*/**/OpenIGTLinkConfig.cmake")
    ):
        pytest.fail(f"OpenIGTLink headers not found (libopenigtlink-dev missing); {INSTALL_HINT}")
    build = tmp_path_factory.mktemp("igtl_interop_build")
    configure = subprocess.run(
        ["cmake", "-S", str(HERE), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release"],
        capture_output=True, text=True, timeout=120,
    )
    if configure.returncode != 0:
        pytest.fail(f"cmake could not configure the interop programs ({INSTALL_HINT}):\n"
                    f"{configure.stdout}\n{configure.stderr}")
    make = subprocess.run(["cmake", "--build", str(build), "--", "-j2"],
                          capture_output=True, text=True, timeout=300)
    if make.returncode != 0:
        pytest.fail(f"building the interop programs failed:\n{make.stdout}\n{make.stderr}")
    return {name: build / name for name in ("igtl_receiver", "igtl_tracker_server")}


class LineReader:
    """Reads a subprocess's stdout lines in a thread; :meth:`get` waits with a timeout."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.lines: queue.Queue[str | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def get(self, timeout: float = 10.0) -> str:
        line = self.lines.get(timeout=timeout)
        if line is None:
            raise EOFError(f"process exited ({self.proc.poll()}); stderr: "
                           f"{self.proc.stderr.read() if self.proc.stderr else ''}")
        return line

    def until(self, prefix: str, timeout: float = 10.0) -> str:
        while True:
            line = self.get(timeout)
            if line.startswith(prefix):
                return line


@pytest.fixture
def run_program():
    """Start a program with piped text stdout; kills it at teardown. Returns LineReader."""
    procs = []

    def start(*args) -> LineReader:
        proc = subprocess.Popen([str(a) for a in args], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        procs.append(proc)
        return LineReader(proc)

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
