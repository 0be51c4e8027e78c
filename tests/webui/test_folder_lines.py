"""The Demonstrations and Coaching folders' status lines (webui.demonstrations, webui.coaching)."""

from __future__ import annotations

from webui.coaching import coaching_html
from webui.demonstrations import demonstration_html


def test_the_folders_lines_name_the_dataset_a_mode_runs_on() -> None:
    ds = {"name": "ana's <reaches>", "version": 2}
    learned = {"phase": 0.5, "stiffness_N_per_m": 300.0, "dataset_version": "abc", "n_demos": 3, "dataset": ds}
    assert "of dataset ana&#x27;s &lt;reaches&gt; v2" in demonstration_html(3, learned, recording=False)
    assert "dataset" not in demonstration_html(3, {**learned, "dataset": None}, recording=False).split("learned on")[1]
    coaching = {"substate": "cooperate", "cycle_state": "waiting", "cycle": 1, "path_version": 1, "dataset": ds}
    assert "(dataset ana&#x27;s &lt;reaches&gt; v2)" in coaching_html(1, coaching)
