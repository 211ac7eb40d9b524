"""The API reference site's generated pages (an MkDocs hook, named in mkdocs.yml), and the check
that every exported name was rendered (``python scripts/docs_pages.py --check site``).

Generated, not written by hand, so a new module gets its page without anyone remembering to:

- ``api/<module>.md``: one page per public module of ``src/pbrl_torchrl`` (no leading underscore),
  rendered by mkdocstrings from the docstrings; packages list the names in their ``__all__``.
- ``library.md``: the README's "Using the building blocks in your own loop" section, as it stands.
- ``examples/<name>.md``: each script in ``examples/`` with its source.

The pages exist only in the build (``mkdocs.structure.files.File.generated``): nothing is written to docs/.
:class:`SphinxRoles` (a griffe extension) turns the docstrings' Sphinx roles into Markdown.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import griffe

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "src" / "pbrl_torchrl"
LIBRARY_HEADING = "## Using the building blocks in your own loop"


def public_modules() -> list[str]:
    """Dotted names of every public module and package, packages before their modules, sorted."""
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if any(p.startswith("_") for p in parts):
            continue
        names.append(".".join(parts))
    return sorted(names, key=lambda n: n.split("."))


def package_exports(module: str) -> list[str]:
    """A package's ``__all__`` (read from the source, without importing it); [] for a module or none."""
    init = PACKAGE.parent.joinpath(*module.split("."), "__init__.py")
    if not init.exists():
        return []
    for node in ast.parse(init.read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in node.targets):
            return [ast.literal_eval(e) for e in node.value.elts]
    return []


def example_scripts() -> list[Path]:
    return sorted((ROOT / "examples").rglob("*.py"))


def example_page(path: Path) -> str:
    rel = path.relative_to(ROOT)
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    first = doc.strip().splitlines()[0] if doc.strip() else ""
    return f"# `{rel}`\n\n{first}\n\n```python\n{path.read_text()}```\n"


def example_page_name(path: Path) -> str:
    return "examples/" + "/".join(path.relative_to(ROOT / "examples").with_suffix(".md").parts)


def library_page() -> str:
    """The README's library section, links into examples/ and docs/ pointed at the site's pages."""
    text = (ROOT / "README.md").read_text()
    start = text.index(LIBRARY_HEADING)
    end = text.find("\n## ", start + len(LIBRARY_HEADING))
    body = text[start + len(LIBRARY_HEADING) : end if end >= 0 else None]
    body = re.sub(r"`(examples/[\w/]+)\.py`", r"[`\1.py`](\1.md)", body)
    body = re.sub(r"`docs/(\w+)\.md`", r"[`docs/\1.md`](\1.md)", body)
    return "# Using the building blocks in your own loop\n\nFrom the README." + body


def api_page(module: str) -> str:
    exports = package_exports(module)
    options = ""
    if exports:  # a package: its exported names, each rendered (aliases resolved to where they live)
        members = "\n".join(f"        - {name}" for name in exports)
        options = f"\n    options:\n      members:\n{members}\n"
    return f"# `{module}`\n\n::: {module}{options}\n"


def api_nav() -> list:
    """Nested navigation: one section per package, its page first."""

    def children(prefix: str) -> list:
        out = []
        for name in public_modules():
            if name.rpartition(".")[0] != prefix:
                continue
            sub = children(name)
            page = f"api/{name}.md"
            out.append(
                {name.rsplit(".", 1)[-1]: [{"Overview": page}, *sub]} if sub else {name.rsplit(".", 1)[-1]: page}
            )
        return out

    return [{"pbrl_torchrl": f"api/{PACKAGE.name}.md"}, *children(PACKAGE.name)]


ROLE = re.compile(r":(?:class|func|meth|attr|mod|data|obj|exc):`(~?)([\w.]+)`")


def markdown_roles(text: str) -> str:
    """``:class:`~a.b.C``` -> a cross-reference shown as ``C`` where the target is a full
    ``pbrl_torchrl`` path (strict mode fails on one that resolves nowhere), else inline code."""

    def one(m: re.Match) -> str:
        short, target = m.group(1), m.group(2)
        shown = target.rsplit(".", 1)[-1] if short else target
        return f"[`{shown}`][{target}]" if target.startswith("pbrl_torchrl.") else f"`{shown}`"

    return ROLE.sub(one, text)


class SphinxRoles(griffe.Extension):
    """The docstrings use Sphinx roles (``:class:`X```), which mkdocstrings' Markdown shows raw."""

    def on_object(self, *, obj, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown_roles(obj.docstring.value)


# -- MkDocs hook events ---------------------------------------------------------------------------
def on_config(config):
    nav = config["nav"] or []
    examples = [{str(p.relative_to(ROOT / "examples")): example_page_name(p)} for p in example_scripts()]
    nav += [{"Library example": "library.md"}, {"Examples": examples}, {"API reference": api_nav()}]
    config["nav"] = nav
    return config


def on_files(files, config):
    from mkdocs.structure.files import File

    files.append(File.generated(config, "library.md", content=library_page()))
    for path in example_scripts():
        files.append(File.generated(config, example_page_name(path), content=example_page(path)))
    for module in public_modules():
        files.append(File.generated(config, f"api/{module}.md", content=api_page(module)))
    return files


# -- the check after the build ----------------------------------------------------------------------
def check_site(site: Path) -> list[str]:
    """Names a package exports that its built page has no rendered entry (anchor) for."""
    missing = []
    for module in public_modules():
        html = (site / "api" / f"{module}.html").read_text()
        for name in package_exports(module):
            if f'id="{module}.{name}"' not in html:
                missing.append(f"{module}.{name}")
    return missing


if __name__ == "__main__":
    if sys.argv[1:2] != ["--check"] or len(sys.argv) != 3:
        sys.exit("usage: python scripts/docs_pages.py --check SITE_DIR")
    missing = check_site(Path(sys.argv[2]))
    if missing:
        sys.exit(f"the API site documents none of these exported names: {', '.join(missing)}")
    print(f"API site: {len(public_modules())} module pages; every __all__ name rendered")
