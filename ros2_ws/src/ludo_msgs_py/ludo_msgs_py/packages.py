"""The six LUDO packages, lowest layer first: one place for the list.

A package imports only the ones before it (``tests/test_layers.py`` checks it); ``ludo doctor``
checks them in this order and recordings name their versions in it.
"""

from __future__ import annotations

PACKAGES: tuple[str, ...] = (
    'ludo_msgs_py',
    'ludo_sim',
    'ludo_perception',
    'ludo_policy',
    'ludo_bridge',
    'ludo_bringup',
)
