"""The server layer's modules stay one concept each (read from the sources, nothing imported)."""

from __future__ import annotations

from tests.structure import line_count, sources

# The one module over 800 lines, and why: the wire protocol is one concept (every websocket
# message as a pydantic model, with its validators), and docs/protocol.schema.json is generated
# from it as a whole.
ONE_CONCEPT = {"protocol.py"}


def test_only_one_concept_modules_pass_800_lines() -> None:
    long = {p.name for p in sources("server") if line_count(p) > 800}
    assert long <= ONE_CONCEPT, long


def test_the_study_harness_left_the_server() -> None:
    assert not [p for p in sources("server") if "study" in p.parts or p.name == "operator.py"]
