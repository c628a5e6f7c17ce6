"""The browser's copies of the controller's bit values (web/messages.js) match the Python ones.

The telemetry stream sends ``safety_events`` and ``flags`` as integers; the dashboard decodes
them with the tables of messages.js. Those tables are parsed here from the file itself.
"""

import re
from pathlib import Path

import pytest

from controller.law.safety import Event
from controller.runtime.ipc import Flag, Lifecycle

MESSAGES_JS = Path(__file__).resolve().parents[2] / "web" / "messages.js"


def _js_table(name: str) -> dict[str, int]:
    """The ``export const NAME = { KEY: int, ... };`` table of messages.js."""
    m = re.search(rf"export const {name} = \{{(.*?)\}};", MESSAGES_JS.read_text(), re.S)
    assert m, f"messages.js has no table {name}"
    pairs = re.findall(r"([A-Z_]+):\s*(\d+)", m.group(1))
    assert pairs, f"messages.js table {name} is empty"
    return {k: int(v) for k, v in pairs}


@pytest.mark.parametrize(("js_name", "flag"), [("EVENT_BITS", Event), ("FLAG", Flag)])
def test_the_browser_bit_tables_are_the_controller_flags(js_name, flag):
    assert _js_table(js_name) == {m.name: int(m.value) for m in flag}


def test_the_lifecycle_texts_name_states_the_api_sends():
    states = {s.name.lower() for s in Lifecycle}
    for block in re.findall(r"lifecycles: \{(.*?)\}", MESSAGES_JS.read_text(), re.S):
        keys = set(re.findall(r"(\w+):", block))
        assert keys and keys <= states, keys - states


def test_a_retyped_bit_would_be_caught():
    changed = MESSAGES_JS.read_text().replace("REFERENCE_INVALID: 512", "REFERENCE_INVALID: 513")
    m = re.search(r"export const EVENT_BITS = \{(.*?)\};", changed, re.S)
    table = {k: int(v) for k, v in re.findall(r"([A-Z_]+):\s*(\d+)", m.group(1))}
    assert table != {e.name: int(e.value) for e in Event}
