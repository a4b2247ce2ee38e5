"""What a participant reads before the blind test: the test's rules and how each game works.

The paper's participants "were first introduced to the rules of the games and provided with the
opportunity to play the game by themselves". The page shows the test rules, a short description
of the game, the command that lets the participant play it on the test computer, and a sample
clip marked as a sample.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["GameInfo", "game_info", "test_rules"]


@dataclass(frozen=True)
class GameInfo:
    """How a game is presented to participants.

    Attributes:
        name: display name.
        how_it_works: a few sentences on the game's goal and controls.
        play_command: the command that opens a playable version on this computer, or ``None``.
    """

    name: str
    how_it_works: str
    play_command: str | None


_GAMES: dict[str, GameInfo] = {
    "apple": GameInfo(
        name="Apple game",
        how_it_works=(
            "The player moves an avatar on a walled grid, one cell per tick in any of 8 "
            "directions, or rests. One apple is on the grid at a time; the player collects it by "
            "stepping onto it, and a new one appears at a random cell. An apple that is not "
            "collected in time disappears and reappears elsewhere. The score is the number of "
            "apples collected in 15 seconds."
        ),
        play_command="hybrid-torchrl play apple",
    ),
    "gopher": GameInfo(
        name="Gopher (Atari 2600)",
        how_it_works=(
            "A farmer guards three carrots from a gopher that digs tunnels under the field. The "
            "player moves the farmer left and right and presses fire to fill holes and bonk the "
            "gopher when it surfaces. The game ends when the gopher has eaten every carrot."
        ),
        play_command="hybrid-torchrl play gopher",
    ),
    "torcs": GameInfo(
        name="TORCS racing",
        how_it_works=(
            "A car drives laps of a race track in the TORCS simulator, steering, accelerating and "
            "braking. Stationary cars stand on the track as obstacles and must be driven around. "
            "The score is the distance driven."
        ),
        play_command="hybrid-torchrl play torcs",
    ),
}


def game_info(env_id: str) -> GameInfo:
    """The presentation of the game behind ``env_id`` (matched by name, case-insensitive).

    Unknown games get a generic description and no play command.
    """
    lowered = env_id.lower()
    for key, info in _GAMES.items():
        if key in lowered:
            return info
    return GameInfo(
        name=env_id,
        how_it_works=f"Each clip shows an episode of the environment {env_id}.",
        play_command=None,
    )


def test_rules(n_clips: int, seconds: float) -> str:
    """The rules of the test as the participant reads them."""
    return (
        f"You will watch {n_clips} short clips of about {seconds:g} seconds each. Each clip was "
        "played either by a person at the keyboard or by a computer program; the clips are "
        "shown in a random order and their names reveal nothing. Watch each clip at least once, "
        "then answer whether you think a human or a machine was playing, and, if you can, say "
        "why in the comment box. There are no right answers to aim for: answer what you "
        "believe. You take the test once; answers cannot be changed after they are sent."
    )
