"""``hybrid-torchrl play torcs``: input mapping, the recording loop, and the real command driven
by X key events on a virtual display (Xvfb, xdotool and TORCS's 3D view in software OpenGL).

The TORCS tests fail, not skip, when TORCS, Xvfb or xdotool is missing: CI installs them through
scripts/test.sh (``hybrid-torchrl torcs install`` and scripts/install-test-deps.sh).
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import argparse  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import struct  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from hybrid_torchrl.apps.play import cli as play_cli  # noqa: E402
from hybrid_torchrl.apps.play import torcs as torcs_play  # noqa: E402
from hybrid_torchrl.data import ExpertDataset  # noqa: E402
from hybrid_torchrl.envs.torcs import (  # noqa: E402
    ENV_ID,
    FEATURE_SLICES,
    OBSERVATION_DIM,
    TorcsEnv,
    TorcsHumanProxy,
    TorcsNotInstalledError,
    require_torcs,
)

# One pytest-xdist worker runs this module's tests, so that at most one of their Xvfb servers is
# up at a time: in one suite run on two workers the play command could not open its input window
# on a live-looking Xvfb (SDL: "x11 not available"; the module alone on two workers passes).
pytestmark = pytest.mark.xdist_group("x_display")


@pytest.fixture(scope="module")
def installation():
    try:
        return require_torcs()
    except TorcsNotInstalledError as error:
        pytest.fail(f"TORCS is needed here: {error}", pytrace=False)


class VirtualDisplay:
    """A private Xvfb server whose screen is also a file (``-fbdir``), for screenshots."""

    def __init__(self, fb_dir: Path) -> None:
        missing = [tool for tool in ("Xvfb", "xdotool") if shutil.which(tool) is None]
        if missing:
            pytest.fail(f"{missing} not found: run scripts/install-test-deps.sh", pytrace=False)
        fb_dir.mkdir(parents=True, exist_ok=True)
        self.fb_dir = fb_dir
        read, write = os.pipe()
        # -displayfd: Xvfb picks a free display number itself (no race with other servers).
        self.server = subprocess.Popen(
            [
                "Xvfb",
                "-displayfd",
                str(write),
                "-screen",
                "0",
                "800x600x24",
                "-nolisten",
                "tcp",
                "-fbdir",
                str(fb_dir),
            ],
            pass_fds=(write,),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(write)
        with os.fdopen(read) as answer:
            number = answer.readline().strip()
        if not number:
            self.close()
            pytest.fail("Xvfb did not start", pytrace=False)
        self.name = f":{number}"

    def xdotool(self, *args: str, check: bool = True) -> str:
        out = subprocess.run(
            ["xdotool", *args],
            env={**os.environ, "DISPLAY": self.name},
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        )
        if check and out.returncode != 0:
            raise AssertionError(f"xdotool {' '.join(args)} failed: {out.stderr.strip()}")
        return out.stdout.strip()

    def window(self, *query: str, seconds: float) -> str:
        """The first window ``xdotool search`` finds with ``query``, waiting up to ``seconds``."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            found = self.xdotool("search", *query, check=False).split()
            if found:
                return found[0]
            time.sleep(0.5)
        raise AssertionError(f"no window matching {query} on {self.name} after {seconds} s")

    def screenshot(self, png: Path) -> Path:
        """Saves the screen as PNG (from Xvfb's XWD framebuffer file)."""
        from PIL import Image

        data = (self.fb_dir / "Xvfb_screen0").read_bytes()
        fields = struct.unpack(">25I", data[:100])
        header_size, width, height = fields[0], fields[4], fields[5]
        bytes_per_line, colours = fields[12], fields[19]
        offset = header_size + colours * 12
        pixels = np.frombuffer(data, np.uint8, count=bytes_per_line * height, offset=offset)
        bgrx = pixels.reshape(height, bytes_per_line)[:, : width * 4].reshape(height, width, 4)
        Image.fromarray(np.ascontiguousarray(bgrx[:, :, 2::-1])).save(png)
        return png

    def close(self) -> None:
        # SIGTERM, so that Xvfb removes its lock file and socket.
        self.server.terminate()
        try:
            self.server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.server.kill()
            self.server.wait(timeout=10)


@pytest.fixture
def virtual_display(tmp_path):
    display = VirtualDisplay(tmp_path / "framebuffer")
    try:
        yield display
    finally:
        display.close()


# ---- input mapping (no TORCS) --------------------------------------------------------------------


def test_keyboard_ramps_the_wheel_and_recentres():
    steer = 0.0
    for _ in range(5):  # 5 ticks of 0.02 s at 4 units/s: 0.4
        steer, throttle = torcs_play.keyboard_action(
            steer, left=True, right=False, up=True, down=False, dt=0.02
        )
    assert steer == pytest.approx(0.4) and throttle == 1.0
    for _ in range(20):
        steer, _ = torcs_play.keyboard_action(
            steer, left=True, right=False, up=False, down=False, dt=0.02
        )
    assert steer == 1.0
    steer, throttle = torcs_play.keyboard_action(
        steer, left=False, right=False, up=False, down=True, dt=0.1
    )
    assert steer == pytest.approx(0.6) and throttle == -1.0


def test_gamepad_axes_map_to_steer_and_throttle():
    # Stick half right, right trigger full, left trigger released.
    np.testing.assert_allclose(
        torcs_play.gamepad_action([0.5, 0.0, -1.0, 0.0, 0.0, 1.0]), [-0.5, 1.0]
    )
    np.testing.assert_allclose(
        torcs_play.gamepad_action([0.05, 0.0, 1.0, 0.0, 0.0, -1.0]), [0.0, -1.0]
    )
    np.testing.assert_allclose(torcs_play.gamepad_action([-1.0, -0.7]), [1.0, 0.7])  # 2-axis pad


def test_episode_tensordict_has_dataset_keys():
    obs = np.zeros(OBSERVATION_DIM, np.float32)
    rows = [
        (obs, np.array([0.1, 1.0]), obs + 1, 2.5, False, False),
        (obs + 1, np.array([0.0, -1.0]), obs + 2, 1.0, False, True),
    ]
    td = torcs_play.episode_tensordict(rows)
    assert td.batch_size == torch.Size([2])
    assert td["next", "done"].tolist() == [[False], [True]] and td["next", "truncated"][-1].item()
    assert td["next", "reward"].sum().item() == pytest.approx(3.5)
    assert td["action"].dtype == torch.float32 and td["observation"].shape == (2, 65)


def test_play_without_display_names_the_variable(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    args = type("Args", (), {"record": None, "episodes": 1, "seed": 0})()
    with pytest.raises(ValueError, match=r"\$DISPLAY is not set"):
        torcs_play.play(args)


def test_keyboard_wins_on_its_channels_and_the_gamepad_fills_the_rest():
    pad = np.array([-0.5, 0.8])
    merged = torcs_play.merge_actions((0.3, 1.0), {"left", "up"}, pad)
    np.testing.assert_allclose(merged, [0.3, 1.0])
    np.testing.assert_allclose(torcs_play.merge_actions((0.3, 1.0), {"up"}, pad), [-0.5, 1.0])
    np.testing.assert_allclose(torcs_play.merge_actions((0.3, 0.0), set(), pad), [-0.5, 0.8])
    # A pad at rest leaves the keyboard's wheel returning to the centre.
    np.testing.assert_allclose(torcs_play.merge_actions((0.3, 0.0), set(), np.zeros(2)), [0.3, 0.0])
    np.testing.assert_allclose(torcs_play.merge_actions((0.3, -1.0), {"down"}, None), [0.3, -1.0])


def test_untouched_triggers_count_as_released():
    # SDL reads a trigger that has not moved yet as 0, i.e. half pressed.
    axes = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(
        torcs_play.gamepad_action(axes, triggers_touched=(False, False)), [0.0, 0.0]
    )
    # Right trigger touched and held at 0.6 of its travel; the left one never touched.
    axes[5] = 0.2
    np.testing.assert_allclose(
        torcs_play.gamepad_action(axes, triggers_touched=(False, True)), [0.0, 0.6]
    )


class _FakePad:
    def __init__(self, axes: list[float]) -> None:
        self.axes = axes

    def get_numaxes(self) -> int:
        return len(self.axes)

    def get_axis(self, index: int) -> float:
        return self.axes[index]


def test_person_with_a_gamepad_and_a_person_without(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")

    def no_x_server(display=None):
        raise OSError("no X server")  # as on a machine without X, whatever $DISPLAY says here

    monkeypatch.setattr(torcs_play, "XKeyboard", no_x_server)
    devices = torcs_play.KeyboardGamepadInput()
    try:
        assert devices.x_keyboard is None
        obs = np.zeros(65, np.float32)
        if devices.joystick is None:
            assert devices.devices == "keyboard"
            np.testing.assert_allclose(devices(obs), [0.0, 0.0])  # nothing held: at rest
        # A pad plugged in: left trigger never touched (reads 0), right trigger fully pressed,
        # stick a quarter to the left.
        devices.joystick = _FakePad([-0.25, 0.0, 0.0, 0.0, 0.0, 1.0])
        devices._touched = [False, False]
        assert devices.devices == "keyboard+gamepad"
        np.testing.assert_allclose(devices(obs), [0.25, 1.0])
        devices.joystick.axes[2] = 1.0  # now the brake, fully
        np.testing.assert_allclose(devices(obs), [0.25, 0.0])
        devices.joystick = None  # unplugged: back to the keyboard, wheel returning to centre
        steer, throttle = devices(obs)
        assert 0.0 <= steer < 0.25 and throttle == 0.0
        devices.new_episode()
        assert devices.steer == 0.0
    finally:
        devices.close()


def test_waiting_link_pumps_the_window_and_ends_on_escape():
    class Devices:
        quit = False
        pumps = 0

        def pump(self) -> None:
            self.pumps += 1
            self.quit = self.pumps >= 3  # the person presses Esc during the third pump

    devices = Devices()
    link = torcs_play._AttentiveLink(devices)
    try:
        start = time.monotonic()
        with pytest.raises(torcs_play.SessionEnded):
            link.receive(60.0)  # nothing ever comes
        assert devices.pumps == 3 and time.monotonic() - start < 5.0
    finally:
        link.close()


def test_x_keyboard_sees_keys_held_in_any_window(virtual_display, tmp_path):
    keyboard = torcs_play.XKeyboard(virtual_display.name)
    try:
        assert keyboard.held() == frozenset()
        virtual_display.xdotool("keydown", "Up", "Left")
        assert keyboard.held() == {"up", "left"}
        virtual_display.xdotool("keyup", "Left")
        assert keyboard.held() == {"up"}
        virtual_display.xdotool("keyup", "Up")
        assert keyboard.held() == frozenset()
    finally:
        keyboard.close()
    with pytest.raises(OSError, match="cannot open X display"):
        torcs_play.XKeyboard(":9999")
    # The failure screenshot of the end-to-end test works.
    from PIL import Image

    with Image.open(virtual_display.screenshot(tmp_path / "screen.png")) as image:
        assert image.size == (800, 600)


def test_signals_end_the_session_like_escape():
    devices = type("Devices", (), {"quit": False})()
    # Whatever handled SIGTERM before (another library may have installed one) is restored.
    before = signal.getsignal(signal.SIGTERM)
    with torcs_play._stop_on_signals(devices):
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGTERM)  # the same kill sent to the process group
        time.sleep(0.05)
        assert devices.quit
        time.sleep(1.1)
        with pytest.raises(KeyboardInterrupt):  # a person insisting
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
    assert signal.getsignal(signal.SIGTERM) is before


def test_play_options_reach_the_command():
    parser = argparse.ArgumentParser()
    play_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["play", "torcs", "--record", "x", "--seconds", "5", "--episodes", "2", "--obstacles", "1"]
    )
    assert (args.env, args.record, args.seconds, args.episodes, args.obstacles) == (
        "torcs",
        "x",
        5.0,
        2,
        1,
    )
    assert args.func is torcs_play.play


@pytest.mark.parametrize("profile", ["smoke", "cpu", "paper"])
def test_a_session_parks_the_cars_the_experiment_races_with(profile):
    from hybrid_torchrl.experiments.config import load_config

    parser = argparse.ArgumentParser()
    play_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["play", "torcs", "--record", "x"])
    assert args.obstacles == load_config("torcs", profile).env.obstacles == 3


# ---- the recording loop with a scripted driver ---------------------------------------------------


@pytest.mark.torcs
def test_recording_loop_writes_finished_episodes(installation, tmp_path):
    # The loop of `play torcs` with a scripted input source instead of a person's devices,
    # so the data is labelled human_proxy.
    env = TorcsEnv(max_episode_seconds=1.5, offtrack_seconds=None, reverse_seconds=None)
    proxy = TorcsHumanProxy()
    events = []
    try:
        with ExpertDataset.writer(
            tmp_path / "demo", source="human_proxy", env_id=ENV_ID, policy_id="TorcsHumanProxy"
        ) as writer:
            summaries = play_episodes_logged(env, proxy.act, writer, events)
        calls = iter(range(10**6))
        # Stopping mid-episode records nothing for that episode.
        with ExpertDataset.writer(
            tmp_path / "demo", source="human_proxy", env_id=ENV_ID, policy_id="TorcsHumanProxy"
        ) as writer:
            cut = torcs_play.play_episodes(
                env, proxy.act, episodes=0, writer=writer, should_stop=lambda: next(calls) > 20
            )
    finally:
        env.close()
    assert len(summaries) == 2 and cut == []
    assert events == [("started", 0), ("recorded", 1), ("started", 1), ("recorded", 2)]
    data = ExpertDataset.open(tmp_path / "demo")
    assert data.num_episodes == 2 and data.source == "human_proxy" and data.env_id == ENV_ID
    first = data.episode(0)
    assert first["observation"].shape[1:] == (65,) and first["action"].shape[1:] == (2,)
    assert first["next", "truncated"][-1].item() and not first["next", "done"][:-1].any()
    assert data.episode_returns[0] == pytest.approx(summaries[0]["return"], rel=1e-5)
    assert data.episode_lengths[0] == summaries[0]["steps"] > 50


@pytest.mark.torcs
def test_a_torcs_that_is_gone_ends_the_session_and_drops_its_episode(installation, tmp_path):
    # A person quitting TORCS mid-race (here: SIGTERM to the headless TORCS of the same env).
    devices = type("Devices", (), {"quit": False, "pump": lambda self: None})()
    env = torcs_play._SessionEnv(
        devices,
        max_episode_seconds=30.0,
        offtrack_seconds=None,
        reverse_seconds=None,
        stuck_seconds=None,
        on_bridge_error="raise",
    )
    steps = iter(range(10**6))

    def driver(obs):
        if next(steps) == 20:
            env.process.popen.terminate()
        return np.array([0.0, 1.0])

    try:
        with ExpertDataset.writer(tmp_path / "demo", source="human_proxy", env_id=ENV_ID) as writer:
            with pytest.raises(torcs_play.TorcsClosed, match="TORCS exited with code -15"):
                torcs_play.play_episodes(env, driver, episodes=0, writer=writer)
            assert env.torcs.returncode == -signal.SIGTERM
            # No new 3D view pops up: the session is over.
            with pytest.raises(torcs_play.TorcsClosed, match="TORCS exited"):
                env.reset()
            assert writer.num_episodes == 0
    finally:
        env.close()
    # An env that truncates on a TORCS failure: the cut episode is not recorded either.
    env = TorcsEnv(max_episode_seconds=30.0, offtrack_seconds=None, reverse_seconds=None)
    steps = iter(range(10**6))
    try:
        with ExpertDataset.writer(tmp_path / "demo", source="human_proxy", env_id=ENV_ID) as writer:
            assert torcs_play.play_episodes(env, driver, episodes=1, writer=writer) == []
    finally:
        env.close()
    assert ExpertDataset.open(tmp_path / "demo").num_episodes == 0


@pytest.mark.torcs
def test_3d_view_follows_the_driven_car_from_behind(installation, tmp_path):
    import xml.etree.ElementTree as ElementTree

    from hybrid_torchrl.envs.torcs.race import WATCH_CAMERA, RaceSpec, prepare_local_dir

    # With obstacles the race leader is a parked car, which TORCS's view would follow.
    prepare_local_dir(tmp_path, installation, RaceSpec(obstacles=2), gui=True)
    tree = ElementTree.parse(tmp_path / "config" / "graph.xml")
    screen = tree.find("section[@name='Display Mode']/section[@name='0']")
    assert screen is not None
    values = {e.get("name"): e.get("val") for e in screen}
    assert values == {
        "current driver": "hybridscr",
        "camera head list": str(WATCH_CAMERA[0]),
        "camera": str(WATCH_CAMERA[1]),
    }


@pytest.mark.torcs
def test_torcs_that_cannot_start_fails_the_command(installation, monkeypatch, capsys, tmp_path):
    # The input window on SDL's dummy driver; TORCS on a display nobody serves.
    number = next(n for n in range(4242, 4300) if not os.path.exists(f"/tmp/.X11-unix/X{n}"))
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("DISPLAY", f":{number}")
    args = argparse.Namespace(record=str(tmp_path / "drive"), episodes=1, seed=0, seconds=2.0)
    assert torcs_play.play(args) == 1
    err = capsys.readouterr().err
    assert "TORCS exited with code 1" in err and "failed to open display" in err, err
    assert ExpertDataset.open(tmp_path / "drive").num_episodes == 0


def play_episodes_logged(env, source, writer, events):
    return torcs_play.play_episodes(
        env,
        source,
        episodes=2,
        writer=writer,
        on_event=lambda event, so_far: events.append((event, len(so_far))),
    )


# ---- the real command, driven through the X server ----------------------------------------------


class _Log:
    """The command's output file, searched for its progress lines."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def text(self) -> str:
        return self.path.read_text(errors="replace") if self.path.exists() else ""

    def has(self, line: str) -> bool:
        return line in self.text()

    def wait(self, line: str, seconds: float, process: subprocess.Popen) -> None:
        deadline = time.monotonic() + seconds
        while not self.has(line):
            if process.poll() is not None:
                raise AssertionError(f"the command exited ({process.returncode}) before {line!r}")
            if time.monotonic() > deadline:
                raise AssertionError(f"no {line!r} after {seconds} s")
            time.sleep(0.2)


def _start_race(display: VirtualDisplay, torcs: str, log: _Log, line: str, process) -> None:
    """What a person does in TORCS's menu: Enter until the race is on (the splash screen,
    Race > Quick Race > New Race; after a race, its results pages first)."""
    deadline = time.monotonic() + 90
    while not log.has(line):
        if process.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f"the race did not start: no {line!r}")
        display.xdotool("windowfocus", "--sync", torcs)
        display.xdotool("key", "Return")
        time.sleep(1.5)


@pytest.mark.torcs
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_play_command_records_a_drive_from_x_key_events(installation, virtual_display, tmp_path):
    """Runs ``hybrid-torchrl play torcs --record`` as a person would, on a virtual display.

    The key presses are synthetic X events sent with xdotool, not a person's driving: the
    dataset the command writes here is labelled ``"human"`` because that is how the command
    labels every session, and it lives and dies in pytest's tmp_path (it is never shipped or
    used as demonstrations).

    Episode 1 is driven with Up held and Left held for a second, while TORCS's window has the
    focus (the keys reach the command through the X keyboard state); episode 2 likewise with Up
    and Right, the input window focused. Episode 3 is restarted from TORCS's own menu (Esc,
    Restart Race), which drops it, and its new race is cut short by Esc in the input window (a
    key event only that window receives), so neither is recorded. TORCS renders with software
    OpenGL here, so the timings leave room for a slow frame rate.
    """
    record = tmp_path / "drive"
    log = _Log(tmp_path / "play.log")
    env = {
        **os.environ,
        "DISPLAY": virtual_display.name,
        "SDL_VIDEODRIVER": "x11",  # pygame's real X11 driver (other tests set "dummy")
        "LIBGL_ALWAYS_SOFTWARE": "1",
        "PYTHONUNBUFFERED": "1",
    }
    command = [
        sys.executable,
        "-m",
        "hybrid_torchrl.cli",
        "play",
        "torcs",
        "--record",
        str(record),
        "--seconds",
        "4",
        "--obstacles",
        "1",  # a parked car 80 m ahead: the view must follow the driven car, not the leader
        "--player",
        "xdotool-script",
    ]
    with open(log.path, "wb") as out:
        process = subprocess.Popen(command, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        torcs = virtual_display.window("--name", "torcs-bin", seconds=90)
        inputs = virtual_display.window("--class", torcs_play.WINDOW_CLASS, seconds=30)

        _start_race(virtual_display, torcs, log, "episode 1 started", process)
        virtual_display.xdotool("keydown", "Up")  # TORCS's window has the focus
        time.sleep(0.5)
        virtual_display.xdotool("keydown", "Left")
        time.sleep(1.0)
        virtual_display.xdotool("keyup", "Left")
        log.wait("episode 1 recorded", 60, process)
        virtual_display.xdotool("keyup", "Up")

        _start_race(virtual_display, torcs, log, "episode 2 started", process)
        virtual_display.xdotool("windowraise", inputs)
        virtual_display.xdotool("windowfocus", "--sync", inputs)
        virtual_display.xdotool("keydown", "Up", "Right")
        time.sleep(1.0)
        virtual_display.xdotool("keyup", "Right")
        log.wait("episode 2 recorded", 60, process)
        virtual_display.xdotool("keyup", "Up")

        _start_race(virtual_display, torcs, log, "episode 3 started", process)
        time.sleep(1.0)  # a second into the race, the person restarts it from TORCS's menu
        virtual_display.xdotool("windowfocus", "--sync", torcs)
        virtual_display.xdotool("key", "Escape")  # TORCS's Race Stopped menu
        time.sleep(1.0)
        virtual_display.xdotool("key", "Return")  # its first entry: Restart Race
        log.wait("episode 3 dropped", 60, process)
        deadline = time.monotonic() + 60
        while log.text().count("episode 3 started") < 2:
            assert time.monotonic() < deadline, "the restarted race was not taken up"
            time.sleep(0.2)
        time.sleep(1.0)  # and then quits in the input window, mid-race
        virtual_display.xdotool("windowraise", inputs)
        virtual_display.xdotool("windowfocus", "--sync", inputs)
        virtual_display.xdotool("key", "Escape")
        returncode = process.wait(timeout=60)
    except BaseException:
        try:
            shot = str(virtual_display.screenshot(tmp_path / "failure.png"))
        except Exception as error:  # the failure itself matters more than its picture
            shot = f"(no screenshot: {error!r})"
        print(f"screen at the failure: {shot}\ncommand output:\n{log.text()[-3000:]}")
        raise
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=10)
    output = log.text()
    assert returncode == 0, output[-3000:]
    # The one recording session of every `play` game: a score per episode, then the summary.
    assert "play torcs: stopped\n" in output, output[-3000:]
    assert f"play torcs: 2 episode(s) recorded to {record}, mean score" in output, output[-3000:]
    for index in (1, 2):
        assert f"play torcs: episode {index}: score " in output, output[-3000:]
    assert " m (saved to " in output, output[-3000:]

    data = ExpertDataset.open(record)
    assert data.source == "human" and data.env_id == ENV_ID and data.num_episodes == 2
    assert data.metadata["policy_id"] == "xdotool-script"
    assert data.metadata["user_metadata"]["recorded_with"] == "keyboard"
    assert data.metadata["user_metadata"]["obstacles"] == 1
    speed_x = FEATURE_SLICES["speedX"].start
    for index, sign in ((0, 1.0), (1, -1.0)):
        episode = data.episode(index)
        steer = episode["action"][:, 0].numpy()
        throttle = episode["action"][:, 1].numpy()
        # The keys go down after the race is on and stay down past its end. How many steps
        # pass before the first press depends on how fast xdotool and the log polling run on a
        # loaded machine, so only the order is checked, and that the press lasts 10 steps.
        pressed = int(np.argmax(throttle > 0))
        assert throttle.max() == 1.0 and pressed < len(throttle) - 10, (index, pressed)
        assert (throttle[:pressed] == 0.0).all() and (throttle[pressed:] == 1.0).all(), index
        # The wheel turns to the held arrow's side (left = positive) up to the lock, and
        # returns to the centre once the arrow is released.
        assert (sign * steer >= 0.0).all() and (sign * steer).max() == 1.0, index
        assert steer[-1] == 0.0, index
        distance = float(episode["next", "reward"].sum())
        assert distance > 1.0, (index, distance)
        assert float(episode["next", "observation"][:, speed_x].max()) > 0.0, index
