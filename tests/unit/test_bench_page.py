"""`forcechains bench page`: the benchmarks page from real bench JSON."""
import json

from forcechains.cli import main


def test_page_from_a_real_bench_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "collapse", "--repeats", "1", "--replicas", "2", "--bootstrap", "2", "--skip-errors",
                 "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["meta"]["command"].startswith("forcechains ")
    page = tmp_path / "benchmarks.md"
    assert main(["bench", "page", str(out), "--out", str(page)]) == 0
    text = page.read_text()
    assert text.startswith("# Benchmarks") and "| seconds |" in text
    first = payload["speed"][0]
    assert f"{first['seconds']:.4g}" in text and payload["meta"]["date"] in text
    capsys.readouterr()
    assert main(["bench", "page", str(tmp_path / "missing.json"), "--out", str(page)]) == 2
    assert "expected a bench JSON file" in capsys.readouterr().err
