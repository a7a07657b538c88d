"""The page's protocol constants are generated from the server's declarations, not
copied by hand: the file in web/ is what the generator writes, and the page's modules
take them from it."""

from __future__ import annotations

import re

from server.console.protocol_js import TARGET, generate
from server.control.limits import LIMIT_NAMES
from server.plant.base import FAULT_NAMES, FAULT_NONFINITE


def test_the_pages_protocol_constants_are_the_generated_ones():
    assert TARGET.read_text(encoding="utf-8") == generate(), (
        "web/js/protocol.js is stale: run `python -m server.console.protocol_js`"
    )


def test_every_fault_and_limit_is_named_the_non_finite_command_included():
    text = generate()
    assert f'"{FAULT_NONFINITE}": "{FAULT_NAMES[FAULT_NONFINITE]}"' in text
    for bit, name in LIMIT_NAMES.items():
        assert f'"{bit}": "{name}"' in text


def test_no_page_module_defines_them_itself():
    web = TARGET.parent
    for js in web.glob("*.js"):
        if js == TARGET:
            continue
        src = js.read_text(encoding="utf-8")
        for name in ("PLANT_FAULTS", "LIMITS", "N_AXES", "N_BUTTONS", "FAULT_JOINTS"):
            assert not re.search(rf"\bconst {name}\s*=", src), f"{js.name} defines {name}"
