"""The "updates live / updates stalled" badges: a tab's own and the shared scene's.

Owns the badges' HTML and their style sheet. Each tab's panel starts with a badge that the update
thread re-sends with every slow refresh (10 Hz). Its "live" and "stalled" faces swap by a CSS
animation delayed by ``STALL_AFTER_S``, which restarts whenever the badge's HTML is replaced; so
when the tab stops getting updates, whatever the reason (the server's sender stuck, the update
thread stuck, the network or the socket gone), the browser's own clock turns the badge red and
shows a banner over the view, without a message from the server. The shared scene (no token) has
a second one, sent through the shared buffer: a banner over the view that appears only when the
shared scene stalls. Server side, ``webui.loopsafe.LoopSafety`` notes a connection whose queued
messages are not sent (``ConsoleUI.page_stats``).
"""

from __future__ import annotations

__all__ = ["HEARTBEAT_STYLE_HTML", "STALL_AFTER_S", "heartbeat_html", "scene_heartbeat_html"]

STALL_AFTER_S = 2.0  # no heartbeat for this long: the page shows "updates stalled"

# Both faces of the tab's badge sit in one grid cell (the panel's layout never moves); CSS
# animations delayed by STALL_AFTER_S (fill forwards) hide the live face and show the stalled face
# and a banner over the view once the delay runs out. Replacing a badge's HTML (each heartbeat;
# data-seq makes it differ) makes new elements, whose animations start again: a badge that keeps
# being replaced stays live. The style sheet is its own element, sent once per tab: a style
# element replaced 10 times a second would restyle the whole page each time.
_HB_DELAY = f"0s linear {STALL_AFTER_S:.1f}s forwards"  # an animation that jumps to its end after STALL_AFTER_S
HEARTBEAT_STYLE_HTML = (
    "<style>"
    ".hb{display:grid;font-size:0.85em;font-weight:600}"
    ".hb>span{grid-area:1/1;border-radius:4px;padding:2px 8px;color:white}"
    f".hb-live{{background:#2e8b57;animation:hb-hide {_HB_DELAY}}}"
    f".hb-stalled{{background:#c0392b;visibility:hidden;animation:hb-show {_HB_DELAY}}}"
    ".hb-banner{position:fixed;left:50%;transform:translateX(-50%);z-index:10000;padding:6px 14px;"
    "border-radius:6px;background:#c0392b;color:white;font-weight:700;white-space:nowrap;"
    f"box-shadow:0 2px 10px rgba(0,0,0,.45);visibility:hidden;animation:hb-show {_HB_DELAY}}}"
    "@keyframes hb-hide{to{visibility:hidden}}"
    "@keyframes hb-show{to{visibility:visible}}"
    "</style>"
)


def heartbeat_html(seq: int, rate_hz: float) -> str:
    """A tab's badge: "live" while it keeps being replaced, "updates stalled" (and a banner over
    the view) once STALL_AFTER_S passes without a replacement. ``seq`` makes each differ."""
    return (
        f"<div class='hb hb-tab' data-seq='{seq}'>"
        f"<span class='hb-live'>● updates live · {rate_hz:.0f} frames/s</span>"
        f"<span class='hb-stalled'>⚠ updates stalled: none for over {STALL_AFTER_S:.0f} s</span></div>"
        f"<div class='hb-banner' style='bottom:24px'>⚠ Updates stalled: this page is not live "
        f"(nothing from the server for over {STALL_AFTER_S:.0f} s)</div>"
    )


def scene_heartbeat_html(seq: int) -> str:
    """The shared scene's badge, sent to every tab through the shared buffer: nothing while it
    keeps being replaced, a banner over the view once STALL_AFTER_S passes without one."""
    return (
        f"<div class='hb-shared' data-seq='{seq}'><div class='hb-banner' style='bottom:66px'>"
        f"⚠ Scene updates stalled: the 3D view is not live (none for over {STALL_AFTER_S:.0f} s)</div></div>"
    )
