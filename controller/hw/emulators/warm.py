"""Imported by the rigs' fork server (`rig._MP`): every physics built once, so forked rigs start warm."""

import contextlib

from .rig import warm

# a failure here must not take the fork server down: each rig then builds (and reports) its own
with contextlib.suppress(Exception):
    warm()
