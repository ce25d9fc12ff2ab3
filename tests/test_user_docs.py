"""The user documentation in docs/ names what the code does (statuses, FMUs)."""
from __future__ import annotations

import re
from pathlib import Path

from cosim.runtime.jobs import STATUSES
from cosim.tools.build import SPECS

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_campaign_page_names_the_job_statuses_result_json_holds():
    text = (DOCS / "campaigns.md").read_text()
    quoted = set(re.findall(r"status `(\w+)`", text)) | set(re.findall(r"says\s+`(\w+)`", text))
    assert quoted and quoted <= set(STATUSES), quoted


def test_other_tools_page_names_every_fmu_build_makes():
    text = (DOCS / "other-tools.md").read_text()
    (listing,) = [par for par in text.split("\n\n") if "built by `rcci-cosim build`" in par]
    missing = [name for name in SPECS if f"`{name}`" not in listing]
    assert not missing, f"docs/other-tools.md's list of our FMUs leaves out {missing}"
    assert "three FMUs" not in text
