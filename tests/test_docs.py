"""A clone explains itself: every documentation page and section the code and docs cite exists.

The references checked are repository paths (``docs/...``, ``insmapper_ros/...``, ``tests/...``,
...) in code, configs and docs, and the section numbers cited after a ``docs/spec/*.md`` page or
``docs/style.md`` (``docs/spec/model.md section 2``, ``docs/spec/ros.md sections 2-4``,
``docs/style.md convention 7``).
"""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCANNED = ('insmapper_ros', 'msg_conversions', 'tests', 'benchmarks', 'docs', 'launch_scripts')
SUFFIXES = {'.py', '.md', '.yaml', '.sh', '.cfg', '.toml', '.xml'}
# A repository path: one of the project's top-level folders, then path characters; a '{' or '*'
# marks a pattern (``frame_*.png``), which is not checked.
PATH = re.compile(r'(?<![\w./-])((?:docs|insmapper_ros|msg_conversions|tests|benchmarks|'
                  r'launch_scripts)/[\w./-]*[\w/])(?![\w{*<])')
SECTIONS = re.compile(r'(docs/spec/\w+\.md|docs/style\.md)[`,]?\s+(?:(?:sections?|conventions?)'
                      r'\s+)?(\d+(?:\.\d+)?(?:\s*(?:-|,|and)\s*\d+(?:\.\d+)?)*)')
HEADING = re.compile(r'^#+\s+(\d+(?:\.\d+)?)\.?\s', re.MULTILINE)
CONVENTION = re.compile(r'^(\d+)\.\s', re.MULTILINE)


def _scanned_files() -> list[Path]:
    files = [ROOT / 'README.md', ROOT / 'bags' / 'README.md', ROOT / 'package.xml',
             ROOT / 'pyproject.toml']
    for top in SCANNED:
        files += [p for p in sorted((ROOT / top).rglob('*'))
                  if p.suffix in SUFFIXES and p.is_file() and '__pycache__' not in p.parts
                  and 'fixtures' not in p.parts]
    return files


def _numbers(text: str) -> list[str]:
    """``'2-4'`` -> 2, 3, 4; ``'2, 4'`` -> 2, 4; ``'3.1'`` -> 3.1."""
    out: list[str] = []
    for part in re.split(r'\s*(?:,|and)\s*', text):
        if '-' in part:
            lo, hi = (int(float(x)) for x in part.split('-'))
            out += [str(n) for n in range(lo, hi + 1)]
        else:
            out.append(part.strip())
    return out


def test_every_cited_repository_path_exists():
    missing = []
    for path in _scanned_files():
        if path == Path(__file__).resolve():
            continue  # its patterns are not references
        for match in PATH.finditer(path.read_text(errors='replace')):
            ref = match.group(1).rstrip('.')
            if not (ROOT / ref).exists():
                missing.append(f'{path.relative_to(ROOT)}: {ref}')
    assert not missing, 'references to paths that do not exist:\n' + '\n'.join(missing)


def test_no_reference_leads_outside_the_repository():
    stale = re.compile(r'(?<!docs/)spec/(?:MODEL|ROS|DATA)\.md|(?<![\w/])STYLE\.md')
    found = [f'{p.relative_to(ROOT)}: {m.group(0)}' for p in _scanned_files()
             for m in stale.finditer(p.read_text(errors='replace'))
             if p != Path(__file__).resolve()]
    assert not found, 'references to the specs outside the repository:\n' + '\n'.join(found)


def test_every_cited_section_exists():
    missing = []
    for path in _scanned_files():
        for match in SECTIONS.finditer(path.read_text(errors='replace')):
            page = ROOT / match.group(1)
            text = page.read_text()
            pattern = CONVENTION if page.name == 'style.md' else HEADING
            have = set(pattern.findall(text))
            for number in _numbers(match.group(2)):
                if number not in have:
                    missing.append(f'{path.relative_to(ROOT)}: {match.group(0)!r} ({number})')
    assert not missing, 'cited sections that the page lacks:\n' + '\n'.join(missing)


def test_the_section_parser_reads_ranges_and_lists():
    assert _numbers('2-4') == ['2', '3', '4']
    assert _numbers('2, 4') == ['2', '4']
    assert _numbers('3.1') == ['3.1']
    match = SECTIONS.search('(docs/spec/model.md section 2 "decoder", 3.3)')
    assert match is not None and _numbers(match.group(2)) == ['2']
