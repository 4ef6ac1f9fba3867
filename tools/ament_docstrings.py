"""
Rewrite multi-line docstrings to the ament pep257 convention (summary on line 2).

Usage: ``python tools/ament_docstrings.py FILE...``; edits the files in place. It fixes
D213 (summary on the second line) and D413 (blank line after the last section).
"""

import re
import sys

OPEN = re.compile(r'^(\s*)(r?)"""(\S.*)$')


def rewrite(text):
    """Return ``text`` with its multi-line docstrings restyled."""
    lines = text.split('\n')
    out = []
    inside = False
    has_section = False
    for index, line in enumerate(lines):
        match = OPEN.match(line)
        if not inside and match and not line.rstrip().endswith('"""'):
            indent, prefix, rest = match.groups()
            out.append('%s%s"""' % (indent, prefix))
            out.append('%s%s' % (indent, rest))
            inside, has_section = True, False
            continue
        if not inside and re.match(r'^\s*r?"""$', line) and index + 1 < len(lines) and \
                lines[index + 1].strip() and not lines[index + 1].strip().startswith('"""'):
            out.append(line)
            inside, has_section = True, False
            continue
        if inside:
            if re.match(r'^\s*-{3,}\s*$', line):
                has_section = True
            if line.strip() == '"""' or line.rstrip().endswith('"""'):
                if line.strip() != '"""':
                    indent = re.match(r'^(\s*)', line).group(1)
                    out.append(line.rstrip()[:-3].rstrip())
                    line = indent + '"""'
                if has_section and out and out[-1].strip():
                    out.append('')
                out.append(line)
                inside = False
                continue
        out.append(line)
    return '\n'.join(out)


if __name__ == '__main__':
    for path in sys.argv[1:]:
        with open(path) as handle:
            original = handle.read()
        updated = rewrite(original)
        if updated != original:
            with open(path, 'w') as handle:
                handle.write(updated)
