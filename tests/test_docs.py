"""The docs stand alone (issue 23): no page names a file outside the repository, every relative link resolves,
and the README's measured figures are the ones docs/performance.md's key-figure table states."""

from __future__ import annotations

from pathlib import Path
import re

import pytest

REPO = Path(__file__).parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def key_figures() -> dict[str, str]:
    text = (REPO / "docs" / "performance.md").read_text(encoding="utf-8")
    table = text.split("## Key figures", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `(\w+)` \| [^|]+ \| ([^|]+) \|", table, re.M)
    return {k: v.strip() for k, v in rows}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_no_page_names_a_file_outside_the_repository(page):
    text = page.read_text(encoding="utf-8")
    for bad in ("../shared", "MODEL.md", "STYLE.md", "ARCHITECTURE.md", "../seed"):
        assert bad not in text, (page.name, bad)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_relative_links_resolve(page):
    text = page.read_text(encoding="utf-8")
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" in target or target.startswith("mailto:"):
            continue
        assert (page.parent / target).exists(), (page.name, target)


def test_readme_figures_are_the_key_figures():
    k = key_figures()
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    value = lambda key: k[key].split()[0]  # noqa: E731
    expect = {
        "ellipsoid_refracted": rf"{value('ellipsoid_refracted')} M rays/s on the ellipsoid with refraction on",
        "ellipsoid": rf"{value('ellipsoid')} M rays/s\s+on the ellipsoid with straight rays",
        "first_hit": rf"{value('first_hit')} M rays/s\s+first-hit",
        "first_hit_refracted": rf"{value('first_hit_refracted')} M rays/s first-hit",
        "first_hit_dted_refracted": rf"{value('first_hit_dted_refracted')} M rays/s first-hit with refraction on",
        "first_hit_dted": rf"{value('first_hit_dted')} M rays/s first-hit\s+with straight rays",
        "first_hit_dted_embree": rf"straight rays, {value('first_hit_dted_embree')} Embree",
        "csv_10m_s": rf"10 M rows located with refraction in {value('csv_10m_s')} s",
        "csv_10m_gb": rf"{value('csv_10m_gb')} GB\s+peak RSS",
        "parquet_rows": rf"\({value('parquet_rows')} M rows/s",
        "ortho_4096_s": rf"4096² ortho in {value('ortho_4096_s')} s",
        "demo_first_s": rf"the demo {value('demo_first_s')} s the first time",
        "multilook_mean_m": rf"fixed to {value('multilook_mean_m')} m mean",
        "project_refracted": rf"refraction on at {value('project_refracted')} its straight-ray speed",
        "wheel_demo_first_s": rf"the demo's first run is {value('wheel_demo_first_s')} s",
        "wheel_locate_first_s": rf"\s+`locate`'s {value('wheel_locate_first_s')} s",
        "locate_warm_s": rf"a one-row `locate`\s+takes {value('locate_warm_s')} s warm or first",
    }
    assert set(expect) == set(k), "every key figure is checked"
    for key, pattern in expect.items():
        assert re.search(pattern, readme), (key, pattern)
