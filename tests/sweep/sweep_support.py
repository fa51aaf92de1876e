"""The tiny sweep spec the runner's and the report's tests share (conftest.py runs it)."""

TINY = """\
name: tiny
description: "Two press depths (one invalid), two seeded spots each."
scenario: push
seed: 7
variants: 2
set: {duration: 0.6}
grid:
  hand.script.1.depth: [0.003, -0.001]
vary:
  hand.script.0.lam: {uniform: [0.3, 0.7]}
"""


def write_spec(folder, text: str = TINY, name: str = "tiny.yaml"):
    path = folder / name
    path.write_text(text)
    return path
