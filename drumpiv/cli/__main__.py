"""``python -m drumpiv.cli`` runs the command line (as the ``drumpiv`` entry point does)."""

from drumpiv.cli import _entry

_entry()
