"""Model files shipped with the package: the original toolbox's three examples.

``example1`` (one hinge, a sliding position sensor, a tilted orientation sensor),
``three_link_arm`` (the paper's arm, example 2; the same as
:func:`mocap_graph.simulate.three_link_arm`) and ``hand`` (the hand recording's model). Each
gives exactly the original's segment matrix (tests/test_modelfile.py).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["EXAMPLES", "load", "path"]

#: Names of the shipped model files (``<name>.toml`` in this folder).
EXAMPLES: tuple[str, ...] = ("example1", "three_link_arm", "hand")


def path(name: str) -> Path:
    """The path of the shipped model file ``name`` (one of :data:`EXAMPLES`)."""
    if name not in EXAMPLES:
        raise KeyError(f"no shipped model {name!r}; shipped: {', '.join(EXAMPLES)}")
    return Path(__file__).with_name(f"{name}.toml")


def load(name: str):
    """:func:`mocap_graph.modelfile.load_model_file` of the shipped model ``name``."""
    from ..modelfile import load_model_file

    return load_model_file(path(name))
