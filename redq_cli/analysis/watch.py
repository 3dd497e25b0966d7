"""`redq watch`: play a run's saved policy in a window (render_mode="human"), like the RL Zoo's
`enjoy`.

The policy is loaded and played exactly as `redq eval` plays it (same loader, seeds and actions);
the env draws each step itself at its own frame rate. Without a display there is no window to open,
so the command refuses with a pointer to `redq render`, which writes the same episodes to an mp4
off-screen.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Callable, Mapping, Optional

from redq_cli.algo.config import ConfigError
from redq_cli.algo.envs import make_env_with_render_mode
from redq_cli.analysis.policy import check_counts, choose_run, episode_seeds, load_policy, play


def display_available(
    environ: Optional[Mapping[str, str]] = None, platform: str = sys.platform
) -> bool:
    """True when a window can open: X11 or Wayland is named; on macOS and Windows, or when the user
    chose an SDL video driver (SDL_VIDEODRIVER=dummy gives an invisible window, for tests), when
    pygame starts one. Elsewhere SDL's own fallback is an invisible off-screen driver, which is no
    display."""
    environ = os.environ if environ is None else environ
    if environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"):
        return True
    chosen_driver = environ.get("SDL_VIDEODRIVER")
    if not chosen_driver and platform not in ("darwin", "win32"):
        return False
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # pygame greets on stdout otherwise
    try:
        driver = sdl_driver()
    except ImportError:
        return False
    return driver is not None and (bool(chosen_driver) or driver not in ("offscreen", "dummy"))


def sdl_driver() -> Optional[str]:
    """The video driver SDL starts with (pygame's display, opened and closed again), None when it
    cannot."""
    import pygame

    try:
        pygame.display.init()
    except pygame.error:
        return None
    driver = pygame.display.get_driver()
    pygame.display.quit()  # the env opens its own window
    return driver


def no_display_message(run_dir: Path) -> str:
    named = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    why = f"{named} cannot be opened" if named else "DISPLAY and WAYLAND_DISPLAY are unset"
    return (
        f"no display to open a window on ({why}); write the episodes to an mp4 instead: redq "
        f"render {run_dir}"
    )


def named_display_opens() -> bool:
    """False when DISPLAY (or WAYLAND_DISPLAY) names a server SDL cannot open: SDL then falls back
    to its off-screen driver and the episodes would play in no window. A driver the user chose is
    trusted."""
    if os.environ.get("SDL_VIDEODRIVER"):
        return True
    driver = sdl_driver()
    return driver is not None and driver not in ("offscreen", "dummy")


def watch_run(
    run_dir: Path,
    checkpoint: str = "latest",
    episodes: int = 1,
    seed: Optional[int] = None,
    stochastic: bool = False,
    max_steps: Optional[int] = None,
    note: Callable[[str], None] = print,
) -> list[float]:
    """Play `episodes` episodes in a window; returns their returns."""
    check_counts(episodes, max_steps)
    if not display_available():
        raise ConfigError(no_display_message(run_dir))
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame

    if not named_display_opens():
        raise ConfigError(no_display_message(run_dir))
    policy = load_policy(run_dir, checkpoint)
    env = make_env_with_render_mode(
        policy.config.env_id, policy.config.env_kwargs, "human", "draw in a window", max_steps
    )
    note(
        f"watching {policy.config.experiment_id} on {policy.config.env_id}, checkpoint step "
        f"{policy.step} (close with Ctrl-C)"
    )
    returns = []
    try:
        for index, episode_seed in enumerate(episode_seeds(policy, seed, episodes)):
            episode = play(env, policy, episode_seed, stochastic)
            returns.append(episode.ret)
            note(
                f"episode {index} (seed {episode_seed}): return {episode.ret:.2f}, length "
                f"{episode.length}"
            )
    except pygame.error as exc:  # e.g. DISPLAY names a server that is not there
        raise ConfigError(
            f"cannot draw in a window ({exc}); write an mp4 instead: redq render {run_dir}"
        ) from None
    finally:
        env.close()
    return returns


def watch_command(
    run: Optional[Path],
    runs_dir: Path,
    checkpoint: str,
    episodes: int,
    seed: Optional[int],
    stochastic: bool,
    max_steps: Optional[int],
) -> list[float]:
    return watch_run(choose_run(run, runs_dir), checkpoint, episodes, seed, stochastic, max_steps)
