"""tagrl.results.pages: README.md's and docs/results.md's figures come from generated
blocks or copied tables, never typed (issue #34); copied tables are checked against their
sources like the claims and the headline blocks."""

from __future__ import annotations

from tagrl.results import pages

SOURCE = """# A figure's page

| E | return |
|---|---|
| 16 | 0.888 [0.835, 0.942] |

| other | table |
|---|---|
| 1 | 2.5 |
"""


def test_the_committed_pages_type_no_figure_and_their_copies_are_current(capsys):
    assert pages.main(["--check"]) == 0, capsys.readouterr().err


def test_a_copied_table_is_written_then_checked(tmp_path, capsys):
    (tmp_path / "fig").mkdir()
    (tmp_path / "fig" / "fig.md").write_text(SOURCE)
    page = tmp_path / "page.md"
    page.write_text("Text.\n\n<!-- t:begin (copied: fig/fig.md, table 2) -->\n"
                    "| stale |\n<!-- t:end -->\n\nMore.\n")
    assert pages.main([str(page), "--check"]) == 1
    assert "stale" in capsys.readouterr().err
    assert pages.main([str(page)]) == 0
    text = page.read_text()
    assert "| 1 | 2.5 |" in text and "| stale |" not in text and text.endswith("More.\n")
    assert pages.main([str(page), "--check"]) == 0
    (tmp_path / "fig" / "fig.md").write_text(SOURCE.replace("2.5", "2.6"))
    assert pages.main([str(page), "--check"]) == 1


def test_typed_figures_are_found_outside_blocks_and_fences_only():
    text = "\n".join([
        "The policy found 0.873 of the targets, 12% more.",  # 1: two typed figures
        "Table 3: gamma 0.99, clip 0.2; torch 2.13.0, Ray 2.60, commit 349dc99.",  # 2: settings
        "<!-- x:begin (generated: a command) -->",
        "| model | 0.891 |",
        "<!-- x:end -->",
        "```",
        "found 0.632",
        "```",
        "It decides in 4.0e-05 s, 2.44M env-steps.",  # 9
        "## Running it",
        "took 8.5 s",
    ])
    typed = pages.typed_figures("some/page.md", text)
    assert [(t.line, t.figures) for t in typed] == [
        (1, ("0.873", "12%")), (9, ("4.0", "2.44")), (11, ("8.5",))]
    # a page's checked part ends at its stop heading
    assert [t.line for t in pages.typed_figures("docs/results.md", text)] == [1, 9]


def test_bad_sources_are_one_line(tmp_path, capsys):
    page = tmp_path / "page.md"
    page.write_text("<!-- t:begin (copied: none.md, table 1) -->\n<!-- t:end -->\n")
    assert pages.main([str(page)]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "one.md").write_text(SOURCE)
    page.write_text("<!-- t:begin (copied: one.md, table 3) -->\n<!-- t:end -->\n")
    assert pages.main([str(page)]) == 2
    assert "which has 2" in capsys.readouterr().err
    assert pages.main([str(tmp_path / "missing.md")]) == 2
