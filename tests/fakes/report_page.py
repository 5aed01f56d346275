"""A parsed report.html for tests: its images (decoded) and its tree items (``mmpa_bt.app.report_html``)."""

from __future__ import annotations

import base64
import re
from html.parser import HTMLParser

import numpy as np


class ReportPage(HTMLParser):
    """Every <img> (attributes, decoded image) and every tree item of a page."""

    def __init__(self, text: str):
        super().__init__()
        self.images: list[dict] = []
        self.tree: dict[str, str] = {}
        self.tags: set[str] = set()
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list) -> None:
        a = dict(attrs)
        self.tags.add(tag)
        if tag == "img":
            self.images.append(a)
        if tag == "li" and "data-path" in a:
            self.tree[a["data-path"]] = a["data-status"]

    def image(self, kind: str, k: int | None = None) -> np.ndarray:
        import cv2

        (img,) = [i for i in self.images if i.get("data-kind") == kind and (k is None or i.get("data-k") == str(k))]
        mime, data = re.match(r"data:(image/\w+);base64,(.*)", img["src"]).groups()
        assert mime == "image/png", f"{kind} must be lossless"
        return cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]

    def kinds(self, k: int) -> set[str]:
        return {i["data-kind"] for i in self.images if i.get("data-k") == str(k)}
