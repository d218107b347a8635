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


def test_the_built_in_scenes_are_the_packaged_files_afsi_scenes_show_prints(capsys):
    import tomllib
    from importlib import resources

    folder = resources.files("afsi") / scene.SCENES_DIR
    files = sorted(e.name for e in folder.iterdir() if e.name.endswith(".toml"))
    assert [f[: -len(".toml")] for f in files] == sorted(scene.BUILTIN) and len(files) >= 13
    for name in scene.BUILTIN:
        text = scene.builtin_text(name)
        assert tomllib.loads(text) == scene.BUILTIN[name]
        assert main(["scenes", "--show", name]) == 0
        assert capsys.readouterr().out == text  # the file itself, its comments included
        scene.resolve(name)  # the loader checks each file as a user's
    assert "# dt: the paper's 1e-4 is beyond the explicit coupling's stability limit" in scene.builtin_text("valve2d")
