"""A griffe extension for the API reference: Sphinx cross-reference roles as links.

The docstrings name other objects with Sphinx roles (``:func:`copy_basis_target```,
``:class:`~mlmdp_marl.view.LibraryView```), which Markdown would show as literal text. This
extension rewrites each role, before mkdocstrings renders the docstring, into an *optional*
autorefs link: a link where the named object is on a page of the reference, plain code where it
is not (a private helper, an object of another package). Names are resolved as Sphinx resolves
them: a dotted path as given, a bare name in the docstring's module (and, for ``:meth:`` and
``:attr:``, in its class first); a leading ``~`` shows only the last component.

Used from ``mkdocs.yml`` (mkdocstrings' ``extensions`` option); not part of the package.
"""

from __future__ import annotations

import html
import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(func|class|meth|mod|data|attr|exc|obj|const):`(~?)([A-Za-z_][\w.]*)`")
PACKAGES = ("mlmdp_marl", "envs", "shared_library")


def _candidates(obj: griffe.Object, role: str, target: str) -> list[str]:
    """Full paths the target may name, most specific first."""
    if target.split(".")[0] in PACKAGES:
        return [target]
    module = obj if obj.is_module else obj.module
    out = []
    if role in ("meth", "attr"):
        owner = obj if obj.is_class else obj.parent
        while owner is not None and not owner.is_class and not owner.is_module:
            owner = owner.parent
        if owner is not None and owner.is_class:
            out.append(f"{owner.path}.{target}")
        for member in module.members.values():  # a method named in a module's docstring
            if not member.is_alias and member.is_class and target.split(".")[0] in member.members:
                out.append(f"{member.path}.{target}")
    out.append(f"{module.path}.{target}")
    parent = module.parent
    while parent is not None:  # a sibling module's object, e.g. agents.base.Forager
        out.append(f"{parent.path}.{target}")
        parent = parent.parent
    return out


def _resolve(obj: griffe.Object, path: str) -> str | None:
    """The canonical path of ``path`` if the loaded tree holds it (aliases followed)."""
    root = obj.package
    if path.split(".")[0] != root.name:
        return None
    try:
        found = root[path[len(root.name) + 1 :]] if path != root.name else root
    except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
        return None
    try:
        return found.canonical_path
    except (griffe.AliasResolutionError, griffe.CyclicAliasError):
        return found.path


def _link(obj: griffe.Object, match: re.Match) -> str:
    role, short, target = match.group(1), match.group(2), match.group(3)
    shown = target.rsplit(".", 1)[-1] if short else target
    candidates = _candidates(obj, role, target)
    identifier = next(
        (path for path in map(lambda c: _resolve(obj, c), candidates) if path), candidates[0]
    )
    title = f"<code>{html.escape(shown)}</code>"
    return f'<autoref identifier="{html.escape(identifier)}" optional>{title}</autoref>'


class SphinxRoles(griffe.Extension):
    """Rewrite Sphinx roles in every docstring of a loaded package (see the module)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        stack: list[griffe.Object] = [pkg]
        while stack:
            obj = stack.pop()
            if obj.docstring is not None and ":" in obj.docstring.value:
                obj.docstring.value = ROLE.sub(lambda m, o=obj: _link(o, m), obj.docstring.value)
            for member in obj.members.values():
                if not member.is_alias:
                    stack.append(member)
