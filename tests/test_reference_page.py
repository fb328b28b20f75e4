"""docs/ (REFERENCE.md from pygadget2/tools/reference.py, QUICKSTART.md, API.md): the options
and parameters page lists every option and parameter the code knows, its generated tables are
those of the current code, the code knows every flag and tag of GADGET-2's spec (options.md
§2-§3, parameters.md §4), and the README's and pages' links resolve."""

import os
import re

import pytest

from conftest import REPO_ROOT
from pygadget2 import options, parameters
from pygadget2.tools import reference

PAGE = os.path.join(REPO_ROOT, "docs", "REFERENCE.md")


def _page():
    return open(PAGE, encoding="utf-8").read()


def _row_names(text):
    return re.findall(r"^\| `(\w+)` \|", text, re.M)


def test_page_lists_every_option_and_parameter_once():
    names = _row_names(_page())
    assert sorted(n for n in names if n in options.KNOWN_FLAGS) == sorted(options.KNOWN_FLAGS)
    tags = [tag for tag, _ in parameters.TAGS]
    assert [n for n in names if n not in options.KNOWN_FLAGS] == tags


def test_generated_tables_are_up_to_date():
    text = _page()
    assert reference.render(text) == text, "run: python -m pygadget2.tools.reference"
    assert reference.main(["--check", "--page", PAGE]) == 0


def test_check_detects_a_stale_page(tmp_path):
    stale = tmp_path / "REFERENCE.md"
    stale.write_text(_page().replace("| `PEANOHILBERT` | switch | `domain` |", "| `PEANOHILBERT` | switch | `io` |"))
    assert reference.main(["--check", "--page", str(stale)]) == 1
    assert reference.main(["--page", str(stale)]) == 0
    assert stale.read_text() == _page()


def test_where_column_comes_from_the_code():
    sources = reference.package_sources()
    assert reference.option_users("PEANOHILBERT", sources) == ["domain"]
    assert "gravtree" in reference.tag_users("SofteningBulgeMaxPhys", sources)  # getattr(p, "Softening" + ...)
    assert "logs" in reference.tag_users("EnergyFile", sources)  # named in LOG_TAGS
    assert reference.option_users("CONDUCTION", sources) == []
    assert reference.option_status("SFR", []).startswith("refused:")
    assert reference.option_status("TWODIMS", ["density"]).startswith("implemented; TWODIMS requires PERIODIC")


def test_code_knows_every_flag_and_tag_of_the_spec(shared_dir):
    spec = os.path.join(shared_dir, "spec")
    opts = open(os.path.join(spec, "options.md"), encoding="utf-8").read()
    section = opts[opts.index("## 2. Flags listed"):opts.index("## 4. Refused")]
    flags = set(re.findall(r"^\| (?:\*\*)?([A-Z][A-Z0-9_]+)", section, re.M)) - {"ALLVARS_H"}
    assert len(flags) > 40 and flags <= options.KNOWN_FLAGS, flags - options.KNOWN_FLAGS
    pars = open(os.path.join(spec, "parameters.md"), encoding="utf-8").read()
    section = pars[pars.index("## 4. The tags"):pars.index("## 5.")]
    tags = re.findall(r"^\| \d+ \| (\w+) \|", section, re.M)
    assert tags == [tag for tag, _ in parameters.TAGS]
    if len(tags) != 65:
        pytest.fail("spec lists %d tags" % len(tags))


def test_readme_and_docs_links_resolve_and_pictures_are_small():
    readme = open(os.path.join(REPO_ROOT, "README"), encoding="utf-8").read()
    for page in ("docs/QUICKSTART.md", "docs/REFERENCE.md", "docs/API.md"):
        assert "](%s)" % page in readme, page
    for page in ("QUICKSTART.md", "API.md", "REFERENCE.md"):
        text = open(os.path.join(REPO_ROOT, "docs", page), encoding="utf-8").read()
        for target in re.findall(r"\]\(([^)#]+)\)", text):
            path = os.path.normpath(os.path.join(REPO_ROOT, "docs", target))
            assert os.path.exists(path), (page, target)
            if target.endswith(".png"):
                assert os.path.getsize(path) < 100 * 1024, target
