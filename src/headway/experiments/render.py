"""Rendering the report's blocks as Markdown and as a self-contained HTML page."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Block", "render_html", "render_markdown"]


@dataclass
class Block:
    """One piece of the report: heading, paragraph, table or figure."""

    kind: str  # "h1" | "h2" | "p" | "table" | "img" | "link" (a file beside the report)
    text: str = ""
    header: tuple[str, ...] = ()
    rows: tuple[tuple[str, ...], ...] = ()
    path: str = ""


def render_markdown(blocks: list[Block]) -> str:
    """The blocks as Markdown (figures as relative links)."""
    out = []
    for b in blocks:
        if b.kind == "h1":
            out.append(f"# {b.text}\n")
        elif b.kind == "h2":
            out.append(f"## {b.text}\n")
        elif b.kind == "p":
            out.append(b.text + "\n")
        elif b.kind == "table":
            out.append("| " + " | ".join(b.header) + " |")
            out.append("|" + "---|" * len(b.header))
            out += ["| " + " | ".join(r) + " |" for r in b.rows]
            out.append("")
        elif b.kind == "img":
            out.append(f"![{b.text}]({b.path})\n")
        elif b.kind == "link":
            out.append(f"- [{b.text}]({b.path})\n")
    return "\n".join(out)


def _inline_md(text: str) -> str:
    """The little inline markdown the report uses: **bold** and `code`."""
    t = html.escape(text)
    parts = t.split("**")
    t = "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))
    parts = t.split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def render_html(blocks: list[Block], out_dir: Path) -> str:
    """A self-contained HTML page: figures embedded as data URIs; ``link`` blocks point to
    files beside it (the viewer pages)."""
    body = []
    for b in blocks:
        if b.kind in ("h1", "h2"):
            body.append(f"<{b.kind}>{_inline_md(b.text)}</{b.kind}>")
        elif b.kind == "p":
            body.append(f"<p>{_inline_md(b.text)}</p>")
        elif b.kind == "table":
            head = "".join(f"<th>{html.escape(h)}</th>" for h in b.header)
            rows = "".join(
                "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in b.rows
            )
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        elif b.kind == "img":
            data = (out_dir / b.path).read_bytes()
            mime = "image/gif" if b.path.endswith(".gif") else "image/png"
            uri = f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"
            body.append(f'<figure><img src="{uri}" alt="{html.escape(b.text)}">'
                        f"<figcaption>{html.escape(b.text)}</figcaption></figure>")
        elif b.kind == "link":
            body.append(f'<p><a href="{html.escape(b.path)}">{html.escape(b.text)}</a></p>')
    style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto;line-height:1.4}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
             "padding:3px 6px;font-size:90%}img{max-width:100%}code{background:#f3f3f3}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>headway report</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n")
