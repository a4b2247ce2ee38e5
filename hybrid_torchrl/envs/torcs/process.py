"""One TORCS process running our robot, and the UDP link to it.

:class:`TorcsProcess` starts ``torcs-bin`` on a private local dir (see :mod:`.race`), keeps its
console output in a log file and kills it when asked, when its owner is garbage-collected or at
interpreter exit. The robot also watches the starting process: if that dies, TORCS leaves by
itself within a second, so no TORCS outlives its client.

:class:`HangWatch` decides when a TORCS that has not answered counts as hung, by the CPU time it
used rather than the wall time that passed.

:class:`BridgeLink` is the client end of the binary lock-step protocol: it binds a UDP port that
the robot sends its observations to, and learns the robot's (per-race) port from each packet.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import socket
import subprocess
import tempfile
import time
import weakref
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path

from hybrid_torchrl.envs.torcs.paths import TorcsInstallation
from hybrid_torchrl.envs.torcs.protocol import (
    CMD_RESEND,
    Observation,
    decode_observation,
    encode_action,
)
from hybrid_torchrl.envs.torcs.race import RaceSpec, prepare_local_dir

_LIVE: weakref.WeakSet[TorcsProcess] = weakref.WeakSet()


class TorcsBridgeError(RuntimeError):
    """TORCS died, hung or answered nonsense; the message holds the tail of its log."""


class TorcsProcess:
    """A ``torcs-bin`` process on its own local dir, driven through the ``hybridscr`` robot.

    Args:
        installation: where TORCS lives.
        spec: the race to run.
        robot_env: ``HYBRID_TORCS_*`` settings for the robot (mode, port, timeout, ...).
        gui: run TORCS's 3D interface (needs ``$DISPLAY``) instead of a console race.
        workdir: folder for the local dir and log; a temporary folder (removed on close) if None.
    """

    def __init__(
        self,
        installation: TorcsInstallation,
        spec: RaceSpec,
        robot_env: Mapping[str, str],
        *,
        gui: bool = False,
        workdir: Path | None = None,
    ) -> None:
        self.installation = installation
        self.spec = spec
        self._owns_workdir = workdir is None
        self.workdir = (
            Path(tempfile.mkdtemp(prefix="hybrid-torcs-")) if workdir is None else workdir
        )
        self.local_dir = self.workdir / "local"
        self.log_path = self.workdir / "torcs.log"
        self.race_path = prepare_local_dir(self.local_dir, installation, spec, gui=gui)
        lib = installation.lib_dir
        command = [
            str(installation.binary),
            "-l",
            str(self.local_dir),
            "-L",
            str(lib),
            "-D",
            str(installation.data_dir),
        ]
        if not gui:
            command += ["-r", str(self.race_path)]
        env = dict(os.environ)
        env["LD_LIBRARY_PATH"] = ":".join(
            p for p in (str(lib / "lib"), env.get("LD_LIBRARY_PATH", "")) if p
        )
        env["HYBRID_TORCS_PARENT"] = str(os.getpid())
        env.pop("HYBRID_TORCS_EPISODE", None)
        env.update(robot_env)
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - lives as long as the process
        self.popen = subprocess.Popen(
            command,
            cwd=installation.data_dir,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        self.started = time.monotonic()
        _LIVE.add(self)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def cpu_seconds(self) -> float | None:
        """CPU time TORCS has used so far, all its threads together; None where ``/proc`` does
        not say (another OS, or the process already reaped)."""
        task_dir = Path(f"/proc/{self.pid}/task")
        try:
            # schedstat's first field: nanoseconds on a CPU (stat's ticks are 10 ms coarse)
            return (
                sum(int((task / "schedstat").read_text().split()[0]) for task in task_dir.iterdir())
                / 1e9
            )
        except (OSError, IndexError, ValueError):
            pass
        try:
            fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS  # utime + stime
        except (OSError, IndexError, ValueError):
            return None

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def log_tail(self, lines: int = 15) -> str:
        """The last lines TORCS printed (without its car-setup warnings)."""
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        kept = [line for line in text.splitlines() if "GfParmCheckHandle" not in line]
        return "\n".join(kept[-lines:])

    def kill(self) -> None:
        """Stops TORCS at once (SIGKILL) and reaps it."""
        if self.popen.poll() is None:
            self.popen.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(timeout=10)
        self._log.close()

    def close(self) -> None:
        """Kills TORCS and removes its temporary folder."""
        self.kill()
        _LIVE.discard(self)
        if self._owns_workdir:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def __del__(self) -> None:
        # At interpreter teardown there is nobody left to report an error to.
        with contextlib.suppress(Exception):
            self.close()


_CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


class HangWatch:
    """When a TORCS that has not sent what we wait for counts as hung.

    It counts as hung once it has

    - used ``limit`` seconds of CPU since the wait began (computing without end), or
    - used under ``idle_share`` of one core over the last ``limit`` seconds of wall time
      (stopped, blocked or deadlocked; the robot's own wait wakes once a second, so "no CPU at
      all" would never be seen).

    Both verdicts depend on what TORCS did, not on how busy the machine is. A wall-clock limit
    does: on a loaded machine a TORCS that gets little CPU can pass it while it is still
    working, and the episode it cuts short is one that the same run on an idle machine plays
    to its end, so the two runs diverge from there. Where the CPU time cannot be read,
    ``limit`` seconds of wall time decide.

    Args:
        limit: seconds, of CPU or of near-idle wall time.
        cpu_seconds: reads TORCS's CPU time so far (:meth:`TorcsProcess.cpu_seconds`).
        now: the wall clock.
        idle_share: the share of a core below which TORCS counts as idle.
    """

    def __init__(
        self,
        limit: float,
        cpu_seconds: Callable[[], float | None],
        *,
        now: Callable[[], float] = time.monotonic,
        idle_share: float = 0.02,
    ) -> None:
        self.limit = float(limit)
        self.idle_share = float(idle_share)
        self._cpu_seconds = cpu_seconds
        self._now = now
        self._start = now()
        self._start_cpu = cpu_seconds()
        self._samples: deque[tuple[float, float]] = deque()
        if self._start_cpu is not None:
            self._samples.append((self._start, self._start_cpu))

    def verdict(self) -> str | None:
        """Why TORCS counts as hung now, or None while it does not."""
        now, cpu = self._now(), self._cpu_seconds()
        if cpu is None or self._start_cpu is None:
            waited = now - self._start
            return f"sent nothing wanted for {self.limit:.1f} s" if waited >= self.limit else None
        used = cpu - self._start_cpu
        if used >= self.limit:
            return f"used {used:.1f} s of CPU without sending anything wanted"
        samples = self._samples
        samples.append((now, cpu))
        # Keep the newest sample at least `limit` old: the window starts there.
        while len(samples) > 1 and samples[1][0] <= now - self.limit:
            samples.popleft()
        then, cpu_then = samples[0]
        if now - then >= self.limit and cpu - cpu_then < self.idle_share * (now - then):
            return (
                f"sent nothing wanted for {now - self._start:.1f} s, the last {self.limit:.1f} s "
                f"of them nearly idle ({cpu - cpu_then:.2f} s of CPU)"
            )
        return None


@atexit.register
def _kill_all() -> None:
    for process in list(_LIVE):
        process.close()


class BridgeLink:
    """The client's UDP socket for the binary protocol.

    Args:
        host: local address to bind; the robot sends to it.
    """

    def __init__(self, host: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.host = host
        self.port: int = self.sock.getsockname()[1]
        self.robot: tuple[str, int] | None = None
        self.last_sent: bytes | None = None

    def receive(self, timeout: float) -> Observation | None:
        """The next observation packet within ``timeout`` seconds, or None."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data, address = self.sock.recvfrom(4096)
            except TimeoutError:
                return None
            except ConnectionRefusedError:
                continue
            obs = decode_observation(data)
            if obs is not None:
                # Each race opens a new robot socket: always answer the latest one.
                self.robot = address
                return obs

    def send(self, packet: bytes) -> None:
        self.last_sent = packet
        if self.robot is not None:
            self.sock.sendto(packet, self.robot)

    def resend_last(self) -> None:
        if self.last_sent is not None and self.robot is not None:
            self.sock.sendto(self.last_sent, self.robot)

    def ask_resend(self, episode: int, tick: int) -> None:
        """Asks the robot for its current observation again (ours may have been lost)."""
        if self.robot is not None:
            self.sock.sendto(encode_action(episode, tick, CMD_RESEND), self.robot)

    def close(self) -> None:
        self.sock.close()
