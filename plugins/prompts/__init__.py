"""Prompt templates of the `anthropic` stage plugins, one Markdown file per stage.

Each file starts with a header block between `---` lines that names the prompt, its
version (bumped whenever the wording changes, and recorded with every LLM exchange) and
the schema the model is expected to answer with; then sections introduced by `## name`
lines (`system`, `user`, and for Stage III the retry sections). Sections are
`string.Template` texts: `$name` is filled in by the plugin, `$$` is a literal dollar.
"""

from __future__ import annotations

import re
import string
from functools import cache
from importlib import resources

from attrs import frozen

SECTION = re.compile(r"^## (?P<name>[a-z][a-z0-9 _:-]*)\s*$", re.MULTILINE)
HEADER_KEYS = ("prompt", "version", "expects")


@frozen
class PromptTemplate:
    name: str
    version: str
    expects: str
    sections: dict[str, str]

    @property
    def ident(self) -> str:
        """What an exchange records: name and version, e.g. scene@3."""
        return f"{self.name}@{self.version}"

    def render(self, section: str, **values: object) -> str:
        """The section with every placeholder filled; a missing value is a KeyError."""
        return string.Template(self.sections[section]).substitute(
            {k: str(v) for k, v in values.items()}).strip() + "\n"

    def static_text(self) -> str:
        """Everything the template says by itself, placeholders removed."""
        return string.Template.pattern.sub("", "\n".join(self.sections.values()))


def parse(text: str, source: str = "<template>") -> PromptTemplate:
    if not text.startswith("---\n"):
        raise ValueError(f"{source}: a prompt template starts with a '---' header block")
    header_text, _, body = text[4:].partition("\n---\n")
    header = {}
    for line in header_text.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            header[key.strip()] = value.strip()
    missing = [k for k in HEADER_KEYS if not header.get(k)]
    if missing:
        raise ValueError(f"{source}: the header lacks {', '.join(missing)}")
    marks = list(SECTION.finditer(body))
    sections = {m["name"]: body[m.end():(marks[k + 1].start() if k + 1 < len(marks) else len(body))]
                for k, m in enumerate(marks)}
    if "system" not in sections or "user" not in sections:
        raise ValueError(f"{source}: a prompt template needs '## system' and '## user' sections")
    return PromptTemplate(header["prompt"], header["version"], header["expects"], sections)


@cache
def load(name: str) -> PromptTemplate:
    """The template `name` (scene, strategy, waypoints) shipped with eflux_plugins."""
    source = resources.files(__name__).joinpath(f"{name}.md")
    return parse(source.read_text(encoding="utf-8"), f"{name}.md")


def names() -> list[str]:
    return sorted(p.name[:-3] for p in resources.files(__name__).iterdir() if p.name.endswith(".md"))
