"""``python -m fcopt.problem``: the problem-file reference (``docs/problem-files.md``)."""

from fcopt.problem import schema_markdown

print(schema_markdown(), end="")
