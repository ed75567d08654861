"""What each labeling key does, in the terminal and in the web page alike: the cursor's moves, a boundary's nudges,
the state keys 1..9 and the help that lists them."""

from __future__ import annotations

from nistbench.domain import Domain
from nistbench.labels.errors import LabelError

BIG_STEP = 10  # frames per Shift+arrow, PageUp/PageDown, and < / >
MID_STEP = 5  # frames per Ctrl+arrow (or Alt+arrow: terminals differ in which they pass on)
MOVES = {"left": -1, "right": 1, "shift-left": -BIG_STEP, "shift-right": BIG_STEP, "pageup": -BIG_STEP,
         "pagedown": BIG_STEP, "ctrl-left": -MID_STEP, "ctrl-right": MID_STEP, "alt-left": -MID_STEP,
         "alt-right": MID_STEP}
NUDGES = {",": -1, ".": 1, "<": -BIG_STEP, ">": BIG_STEP}
COMMANDS = {"← →": "one frame back / on", "Shift+← →": f"{BIG_STEP} frames (also PageUp / PageDown)",
            "Ctrl+← →": f"{MID_STEP} frames (also Alt+← →)", "Home End": "first / last frame",
            "n p": "next / previous boundary or pre-label change",
            "N P": "next / previous change of the primitive (the policy's phase)",
            ", .": "move the boundary nearest the cursor one frame earlier / later (the cursor follows)",
            "< >": f"the same, {BIG_STEP} frames", "x": "remove the boundary nearest the cursor",
            "a": "accept the run's labels as they stand (a reviewed pre-label counts as labelled)",
            "u r": "undo / redo",
            "c": "next frame where the pre-label is uncertain (in a review: the next flagged one)",
            "] [": "next / previous run", "s": "save", "q": "quit", "?": "help"}


def state_keys(domain: Domain) -> dict[str, str]:
    """Keys 1..9 for the domain's states, in its order."""
    if len(domain.states) > 9:
        raise LabelError(f"the labeler has keys for 9 states; domain {domain.name!r} has {len(domain.states)}")
    return {str(i + 1): s for i, s in enumerate(domain.state_names)}


def help_text(domain: Domain) -> str:
    keys = "  ".join(f"{k} {s}" for k, s in state_keys(domain).items())
    return (f"state from the cursor to the next boundary: {keys}\n"
            + "\n".join(f"  {k:<10} {v}" for k, v in COMMANDS.items()))
