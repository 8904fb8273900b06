"""A throw-away PostgreSQL cluster on loopback (Debian's binaries), for benchmarks that
need a server when the user names none: initdb in a temporary folder, a free port, and
``stop()`` removes it. ``initdb`` and ``postgres`` refuse to run as root; as root they
run as the ``postgres`` user."""
from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile

from ..service.testing import free_port


def _bin():
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"),
                   key=lambda p: [int(x) for x in p.split("/")[4].split(".") if x.isdigit()])
    if not found:
        raise FileNotFoundError("no PostgreSQL under /usr/lib/postgresql (apt-get install "
                                "postgresql), or name a server with --store")
    return os.path.dirname(found[-1])


class ThrowAwayCluster:
    """``with ThrowAwayCluster() as url: ...``: a fresh cluster and database."""

    def __init__(self):
        self.dir = None
        self.url = None

    def start(self):
        b = _bin()
        self.dir = tempfile.mkdtemp(prefix="crowdskill-pg-")
        as_ = []
        if os.geteuid() == 0:
            shutil.chown(self.dir, "postgres")
            as_ = ["runuser", "-u", "postgres", "--"]
        self._as, self._b = as_, b
        port = free_port()
        data = os.path.join(self.dir, "data")
        run = dict(check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        subprocess.run([*as_, f"{b}/initdb", "-D", data, "-U", "crowdskill", "--auth=trust",
                        "-E", "UTF8"], **run)
        subprocess.run([*as_, f"{b}/pg_ctl", "-D", data, "-l",
                        os.path.join(self.dir, "server.log"), "-w", "-o",
                        f"-c listen_addresses=127.0.0.1 -p {port} -k {self.dir} "
                        "-c max_connections=200", "start"], **run)
        subprocess.run([*as_, f"{b}/createdb", "-h", "127.0.0.1", "-p", str(port), "-U",
                        "crowdskill", "crowdskill"], **run)
        self.url = f"postgresql://crowdskill@127.0.0.1:{port}/crowdskill"
        return self.url

    def stop(self):
        if self.dir is None:
            return
        subprocess.run([*self._as, f"{self._b}/pg_ctl", "-D", os.path.join(self.dir, "data"),
                        "-m", "fast", "-w", "stop"], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        shutil.rmtree(self.dir, ignore_errors=True)
        self.dir = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
