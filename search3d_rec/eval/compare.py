"""The benchmark tables of two geometries side by side: the given mesh and the fused (headline) path."""

from __future__ import annotations

from search3d_rec.eval.synthetic import PAPER_SOURCE, table_rows


def comparison_rows(given: dict, fused: dict) -> list[tuple[str, str, str, str, str]]:
    """(section, metric, given, fused, paper) rows, in the given table's order; a metric only one
    geometry has (a retrieval query whose class survives in one mesh only) shows "–" in the other."""
    rows: dict[tuple[str, str], list[str]] = {}
    for column, summary in enumerate((given, fused)):
        for section, metric, ours, paper in table_rows(summary):
            row = rows.setdefault((section, metric), ["–", "–", paper])
            row[column] = ours
    return [(section, metric, *values) for (section, metric), values in rows.items()]


def format_comparison(given: dict, fused: dict, fusion: dict | None = None) -> str:
    """One rich table: given-mesh and fused-mesh numbers (percent) beside the paper's."""
    from rich.console import Console
    from rich.table import Table

    setup = fused.get("setup", {})
    title = (
        f"Search3D on synthetic {setup.get('kind', '')} rooms, seeds {setup.get('seeds', '')}, sensor "
        f"{setup.get('sensor', 'clean')}, poses {setup.get('poses', 'input')}, encoder {setup.get('encoder', '')}, "
        f"objects {setup.get('objects', '')} (percent)"
    )
    table = Table(title=title, title_justify="left")
    table.add_column("metric")
    table.add_column("given mesh", justify="right")
    table.add_column("fused mesh", justify="right")
    table.add_column(PAPER_SOURCE, justify="right")
    section = None
    for sec, metric, a, b, paper in comparison_rows(given, fused):
        if sec != section:
            if section is not None:
                table.add_section()
            table.add_row(f"[bold]{sec}[/bold]", "", "", "")
            section = sec
        table.add_row(metric, a, b, paper)
    console = Console(width=150, record=True)
    with console.capture() as capture:
        console.print(table)
    lines = [capture.get().rstrip()]
    for name, s in (("given", given), ("fused", fused)):
        rooms = ", ".join(
            f"{r['name']}: {r['objects']} objects, {r['segments']}→{r['segments after merging']} segments, "
            f"{r['seconds']:.0f} s"
            for r in s.get("rooms", [])
        )
        lines.append(f"{name}: {rooms}")
    if fusion:
        lines.append(
            "fusion: "
            + ", ".join(
                f"{r['name']}: {r['vertices']} vertices, {r['labelled'] * 100:.1f} % labelled, {r['seconds']:.0f} s"
                + (" (cached)" if r["cached"] else "")
                for r in fusion["rooms"]
            )
            + f"; GT carried by nearest GT vertex within {fusion['transfer_distance'] * 100:.0f} cm"
        )
    return "\n".join(lines)
