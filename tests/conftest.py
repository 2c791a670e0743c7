"""Shared pytest set-up: the bad-input suite's size and its tally (tests/inputs/test_bad_inputs.py;
tests/inputs/test_bad_inputs_more.py, issue 38's surfaces, adds its rows to the same tally).

``CASN_FUZZ=full`` runs that suite at full size (over 10,000 generated bad inputs); the
default is a CI size. ``CASN_FUZZ_TALLY=path.json`` also writes the tally there.
"""

from __future__ import annotations

import json
import os
import sys


def pytest_terminal_summary(terminalreporter):
    module = sys.modules.get("test_bad_inputs")
    tally = getattr(module, "TALLY", None)
    if not tally:
        return
    columns = module.TALLY_COLUMNS
    write = terminalreporter.write_line
    write("")
    write(f"bad-input tally ({os.environ.get('CASN_FUZZ', 'ci')} profile)")
    write("| class | " + " | ".join(columns) + " |")
    write("|---|" + "---|" * len(columns))
    total = dict.fromkeys(columns, 0)
    for name in sorted(tally):
        row = tally[name]
        write(f"| {name} | " + " | ".join(str(row.get(c, 0)) for c in columns) + " |")
        for c in columns:
            total[c] += row.get(c, 0)
    write("| **all** | " + " | ".join(str(total[c]) for c in columns) + " |")
    path = os.environ.get("CASN_FUZZ_TALLY")
    if path:
        with open(path, "w") as f:
            json.dump({k: dict(v) for k, v in tally.items()}, f, indent=1, sort_keys=True)
