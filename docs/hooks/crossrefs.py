"""MkDocs hook: turn the Sphinx roles of the docstrings into links.

The library's docstrings are Google style with Sphinx cross-reference roles
(``:class:`~casn_marl.world.world.CrowdWorld```). Rendered as Markdown, such a role becomes the
text ``:class:`` followed by a code span. Once every page is rendered (all anchors known),
this hook rewrites each role into an ``<autoref>`` that mkdocs-autorefs resolves into a
link, or, when no page documents the target, into a plain code span (so it can never
produce a strict-mode warning).

Resolution tries, in order: the name as written; ``casn_marl.<name>``; the name relative
to the module (and its parents) the page documents; then, for each of those that names an
importable object, the path where the object is defined (a name re-exported by a package,
``casn_marl.world.CrowdWorld``, or by a deprecated alias module, is documented there).
"""

from __future__ import annotations

import html
import importlib
import re
import warnings

from mkdocs.plugins import event_priority

# :role:<code>~target</code> or :role:<code>title &lt;target&gt;</code>; a "Returns: A
# :class:`X`" line loses its first colon to griffe's "type: description" split.
_ROLE = re.compile(
    r"(?::|(?<=>))(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):"
    r"<code>(?P<body>[^<]+)</code>"
)
_EXPLICIT = re.compile(r"^(?P<title>.+?)\s*&lt;(?P<target>[^&]+)&gt;$")
_ANCHOR = re.compile(r'id="(casn_marl[\w.]*)"')
_PAGE_MODULE = re.compile(r'id="(casn_marl(?:\.\w+)*)"')


def _candidates(target: str, module: str | None) -> list[str]:
    names = [target, f"casn_marl.{target}"]
    while module:
        names.append(f"{module}.{target}")
        module = module.rpartition(".")[0]
    return names


def _defined_at(name: str) -> str | None:
    """The path where the object ``name`` names is defined (``module.qualname``), or None."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)  # the alias modules
                obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr, None)
        if obj is None:
            return None
        if i == len(parts):  # a module
            return obj.__name__
        module, qualname = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
        return f"{module}.{qualname}" if module and qualname else None
    return None


@event_priority(0)  # before mkdocs-autorefs (-50) resolves the <autoref> tags
def on_env(env, config, files):
    pages = [f.page for f in files if f.page is not None and f.page.content]
    anchors: set[str] = set()
    for page in pages:
        anchors.update(_ANCHOR.findall(page.content))

    for page in pages:
        first = _PAGE_MODULE.search(page.content)
        module = first.group(1) if first else None

        def replace(match: re.Match, module=module) -> str:
            body = match["body"].strip()
            explicit = _EXPLICIT.match(body)
            if explicit:
                title, target = explicit["title"], explicit["target"].strip()
            else:
                target = body.lstrip("~").rstrip("()")
                title = target.rpartition(".")[2] if body.startswith("~") else target
            names = _candidates(target.lstrip("."), module)
            names += [_defined_at(name) for name in names if name.startswith("casn_marl.")]
            for name in names:
                if name in anchors:
                    return (
                        f'<autoref identifier="{html.escape(name)}"><code>{title}</code></autoref>'
                    )
            return f"<code>{title}</code>"

        page.content = _ROLE.sub(replace, page.content)
    return env
