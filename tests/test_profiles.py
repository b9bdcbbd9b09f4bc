"""Evidence-ranked profiles (PROTOCOL.md §8): the settings registry, the named built-ins, profile
files with a base, and `tetra-conform profiles`."""
import json
import sys
import tomllib
from pathlib import Path

import pytest

from tetra_conformance.conformance.cli import main
from tetra_conformance.spec import ProfileError, load_profile
from tetra_conformance.spec import settings as S
from tetra_conformance.spec.profile import PROFILES_DIR, builtin_names

DISPUTED = {"drive.aa_idle_error", "drive.bv_heading", "drive.ac1_theta", "drive.pe_command",
            "drive.parameter_6", "drive.bv_estop_reply", "power.extensions",
            "power.mask_encoding", "power.binary_words.PN", "power.lt_meaning"}


def test_every_disputed_fact_of_section_8_is_a_setting():
    assert DISPUTED <= set(S.BY_KEY)


def test_defaults_follow_the_highest_ranked_source_or_say_why():
    assert S.ranking_problems() == []
    for s in S.SETTINGS:
        assert len(s.alternatives) >= 2, s.key


def test_the_ranking_check_catches_a_default_that_ignores_the_ranking():
    seeded = S.Setting("drive.x", "t", "§8", (S.Alternative(1, ("field",), "a"),
                                              S.Alternative(2, ("ex",), "b")), chosen=2)
    assert S.ranking_problems((seeded,)) and "top-ranked" in S.ranking_problems((seeded,))[0]
    typo = S.Setting("drive.y", "t", "§8", (S.Alternative(1, ("feild",), "a"),
                                            S.Alternative(2, ("ex",), "b")))
    assert "unknown source tag" in S.ranking_problems((typo,))[0]


def test_default_toml_holds_no_disputed_setting():
    data = tomllib.loads((PROFILES_DIR / "default.toml").read_text())
    assert [s.key for s in S.SETTINGS if S.lookup(data, s.key) is not None] == []


def test_the_default_profile_is_the_registry_default():
    p = load_profile("default")
    assert p.settings() == {s.key: s.default for s in S.SETTINGS}
    assert p.setting("drive.aa_idle_error") == 0x30 and p.setting("power.extensions") is True


def test_builtins_pick_alternatives_of_their_kind():
    assert builtin_names()[:1] == ["default"] and {"manual", "vendor-host"} <= set(builtin_names())
    manual = load_profile("manual")
    for key, value in manual.settings().items():
        alt = S.setting(key).alternative(value)
        assert alt is not None, key
        # the manual's reading: [doc]/[ex], or the reference before §8 where the manual is silent
        assert set(alt.sources) & {"doc", "ex", "ref"} or key == "drive.bv_estop_reply", key
    vendor = load_profile("vendor-host")
    assert vendor.differs_from_default()
    for key, value in vendor.differs_from_default().items():
        assert "host" in S.setting(key).alternative(value).sources, key
    assert vendor.setting("drive.bv_estop_reply") == "full"
    assert vendor.setting("power.mask_encoding") == "byte"


def test_manual_is_what_the_project_did_before_section_8():
    m = load_profile("manual")
    assert m.setting("drive.aa_idle_error") == 0x32 and m.setting("power.extensions") is False
    assert 6 not in m.table("drive", "parameters") and 6 in load_profile("default").table("drive", "parameters")


def test_a_profile_file_starts_from_its_base(tmp_path):
    f = tmp_path / "fw.toml"
    f.write_text('base = "manual"\n[drive]\naa_idle_error = 0x20\n')
    p = load_profile(f)
    assert p.name == "fw" and p.bases == ("manual", "default")
    assert p.setting("drive.aa_idle_error") == 0x20          # open range: a learned byte
    assert p.setting("drive.ac1_theta") == "degrees"          # from manual
    assert p.origins["drive.aa_idle_error"] == str(f) and p.origins["drive.ac1_theta"] == "manual"
    g = tmp_path / "plain.toml"
    g.write_text("[power]\nmask_encoding = \"byte\"\n")      # no base: laid over default
    assert load_profile(g).bases == ("default",) and load_profile(g).setting("power.extensions") is True


@pytest.mark.parametrize("text, needle", [
    ('base = "nope"\n', "base = 'nope'"),
    ('[drive]\nac1_theta = "radians"\n', "[drive] ac1_theta = 'radians': expected"),
    ('[power]\nextensions = "yes"\n', "extensions"),  # the type check (profile_types) or ours
    ('[drive]\naa_idle_error = 300\n', "300 is outside 0..255"),
    ('[power.binary_words]\nPN = 7\n', "[power.binary_words] PN = 7"),
])
def test_a_bad_profile_file_names_the_file_and_key(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ProfileError) as e:
        load_profile(f)
    assert str(f) in str(e.value) and needle in str(e.value)


def test_an_unknown_name_says_which_exist():
    with pytest.raises(ProfileError, match="built-in: default, manual, vendor-host"):
        load_profile("vendorhost")


def test_profiles_cli(capsys):
    assert main(["profiles"]) == 0
    out = capsys.readouterr().out
    assert "manual" in out and "vendor-host" in out and "drive.aa_idle_error=0x32" in out
    assert main(["profiles", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows][:1] == ["default"] and rows[0]["differs"] == {}
    assert main(["profiles", "show", "manual"]) == 0
    out = capsys.readouterr().out
    assert "drive.aa_idle_error = 0x32  [ex]  set by manual" in out
    assert "0x30             [host]" in out               # the alternative, with its tag
    assert main(["profiles", "show", "default", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    theta = next(r for r in data["settings"] if r["key"] == "drive.ac1_theta")
    assert theta["value"] == "tenths-decimal" and theta["why_default"]
    assert len(theta["alternatives"]) == 3
    assert main(["profiles", "show", "nope"]) == 2


def test_every_command_that_takes_a_profile_takes_a_name(capsys):
    assert main(["decode", "--profile", "manual", "--board", "power", "02 50 45 36 33 03 13"]) == 0
    assert main(["decode", "--profile", "nope", "02 43 47 03 07"]) == 2
    assert "no such profile file or built-in profile" in capsys.readouterr().err


def test_the_readme_lists_every_setting_with_its_default():
    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    section = readme[readme.index("### Device profiles"):readme.index("### Hypothesis strategies")]
    for s in S.SETTINGS:
        row = next((l for l in section.splitlines() if l.startswith(f"| `{s.key}` |")), None)
        assert row is not None, s.key
        shown = json.dumps(s.default) if not isinstance(s.default, int) or isinstance(s.default, bool) \
            else (f"0x{s.default:02X}" if s.default > 9 else str(s.default))
        assert f"`{shown}`" in row.split("|")[2], (s.key, shown, row)
