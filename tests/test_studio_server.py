"""Serving rules of the studio, without a browser: a busy port is an error naming it (viser would
quietly move to another), a non-loopback host is warned about, and the simulator never imports
the UI."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tng_studio.errors import UsageError
from tng_studio.studio import Studio, StudioConfig, host_warning


def test_a_busy_port_is_an_error_that_names_it(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(UsageError, match=rf"port {port} on 127.0.0.1 is busy.*--port"):
            Studio.start(StudioConfig(root=tmp_path / "busy", port=port))


def test_only_loopback_hosts_go_without_a_warning() -> None:
    assert host_warning("127.0.0.1") is None and host_warning("localhost") is None and host_warning("::1") is None
    warning = host_warning("0.0.0.0")
    assert warning is not None and "token" in warning and "ssh -L 8080:127.0.0.1:8080" in warning and "trusted network" in warning


def test_a_project_of_another_world_is_refused(tmp_path: Path) -> None:
    from tng_studio.store import ProjectStore

    ProjectStore.create(tmp_path / "p", "loops").close()
    with pytest.raises(UsageError, match="was taught in world 'loops'"):
        Studio.start(StudioConfig(root=tmp_path / "p", world="office", port=0))


def test_the_simulator_does_not_import_the_studio() -> None:
    code = "import sys, sim.sim, sim.topdown; print(any(m.startswith(('viser', 'tng_studio')) for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
