"""The scene-key reference is generated from the schema and kept in docs/scene-keys.md: every key
documented, none documented that the schema lacks, and the committed page the generated one."""

from __future__ import annotations

import pathlib

from afsi import scene
from afsi.cli import main

PAGE = pathlib.Path(__file__).resolve().parents[1] / "docs" / "scene-keys.md"


def test_every_schema_key_is_documented_and_no_other():
    keys = scene._schema_keys()
    assert set(scene.KEY_DOCS) == set(keys), {
        "undocumented": sorted(set(keys) - set(scene.KEY_DOCS)),
        "stale": sorted(set(scene.KEY_DOCS) - set(keys)),
    }
    for key, (meaning, default, _unit) in scene.KEY_DOCS.items():
        assert meaning.strip() and default.strip(), key
    assert set(scene.VALUE_KINDS) <= set(keys)  # every checked kind is a key of the schema


def test_the_committed_reference_is_the_generated_one():
    assert PAGE.read_text() == scene.key_reference(), "docs/scene-keys.md is stale: regenerate it with `afsi scenes --keys > docs/scene-keys.md`"


def test_afsi_scenes_keys_prints_the_reference(capsys):
    assert main(["scenes", "--keys"]) == 0
    out = capsys.readouterr().out
    assert out == scene.key_reference()
    assert "| `fluid.density` | the fluid's density | a finite number > 0 (a mass density) |" in out
