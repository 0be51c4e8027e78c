"""The browser console (viser): the cell, the operator's hand gizmo, cues, meters, plots.

``ConsoleUI(session, host=..., port=..., token=...)`` serves one session's page; see
``webui.console``.
"""

from .console import ConsoleUI

__all__ = ["ConsoleUI"]
