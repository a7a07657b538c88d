"""A real PostgreSQL server for the training database's tests (SPEC §13): Debian's
package (`make test` installs it), a throwaway cluster on a free loopback port, stopped
with the tests, and by itself if the test process dies."""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from server.tools.launch import free_port


def _bin() -> Path:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if not found:
        pytest.fail("PostgreSQL is missing: `make test` installs Debian's postgresql package")
    return Path(found[-1]).parent


class Postgres:
    """initdb → start() / stop() (mid-test too) → close()."""

    def __init__(self) -> None:
        self.bin = _bin()
        self.dir = Path(tempfile.mkdtemp(prefix="trep-pg-"))
        self.data = self.dir / "data"
        self.port = free_port()
        self.url = f"postgresql://postgres@127.0.0.1:{self.port}/trep"
        # PostgreSQL refuses to run as root: as its own user there (the package made it)
        self.as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
        if self.as_user:
            shutil.chown(self.dir, "postgres")
        self._run("initdb", "-D", str(self.data), "-A", "trust", "-U", "postgres", "--no-sync")
        self.start()
        self._run("createdb", "-h", "127.0.0.1", "-p", str(self.port), "-U", "postgres", "trep")
        # a watchdog: the server stops with this test process, however that ends
        watch = (f"while kill -0 {os.getpid()} 2>/dev/null; do sleep 2; done; "
                 f"{' '.join(self.as_user)} {self.bin / 'pg_ctl'} -D {self.data} -m immediate "
                 f"stop; rm -rf {self.dir}")  # fmt: skip
        subprocess.Popen(["sh", "-c", watch], start_new_session=True, cwd="/",
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip

    def _run(self, tool: str, *args: str) -> None:
        # (from its own folder: the postgres user may not enter the project's)
        out = subprocess.run([*self.as_user, str(self.bin / tool), *args], capture_output=True,
                             text=True, timeout=60, cwd=self.dir)  # fmt: skip
        assert out.returncode == 0, f"{tool}: {out.stdout}{out.stderr}"

    def start(self) -> None:
        opts = (f"-p {self.port} -c listen_addresses=127.0.0.1 -c fsync=off "
                f"-c unix_socket_directories={self.dir}")  # fmt: skip
        self._run("pg_ctl", "-D", str(self.data), "-l", str(self.dir / "log"), "-o", opts,
                  "-w", "-t", "30", "start")  # fmt: skip

    def stop(self) -> None:
        self._run("pg_ctl", "-D", str(self.data), "-m", "fast", "-w", "stop")
        time.sleep(0.1)

    def close(self) -> None:
        pg_ctl = [*self.as_user, str(self.bin / "pg_ctl"), "-D", str(self.data)]
        subprocess.run([*pg_ctl, "-m", "immediate", "stop"], capture_output=True, timeout=30,
                       cwd=self.dir)  # fmt: skip
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture(scope="module")
def postgres():
    pg = Postgres()
    yield pg
    pg.close()
