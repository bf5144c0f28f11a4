"""The README's two commands are exactly what CI runs."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _command(script):
    lines = [ln for ln in (ROOT / ".ci" / script).read_text().splitlines() if ln and not ln.startswith(("#", "set "))]
    assert len(lines) == 1, lines
    return lines[0]


def test_readme_commands_match_ci():
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)\n```", readme, flags=re.S)
    main_job = re.search(r"^MAIN_JOB='(.*)'$", (ROOT / ".ci" / "main_job.sh").read_text(), flags=re.M)
    assert blocks[0].strip() == main_job.group(1)
    assert blocks[1].strip() == _command("test.sh")
    assert readme.index(blocks[1]) < readme.index("**forcechains** is")  # the commands come first
