"""XML files we write (JUnit reports): XML 1.0 cannot hold NUL, most control characters, lone
surrogates or U+FFFE/U+FFFF, and ElementTree writes them anyway, giving a file no parser reads.
Every writer goes through `write_xml`, which replaces what XML cannot hold by U+FFFD."""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET

_NOT_XML = None   # compiled on first use: ~15 ms, paid by every command that imports this


def xml_text(text) -> str:
    global _NOT_XML
    if _NOT_XML is None:
        _NOT_XML = re.compile("[^\t\n\r\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
    return _NOT_XML.sub("\ufffd", str(text))


def write_xml(root: ET.Element, path) -> None:
    """Write `root` as UTF-8 with a declaration, every name, value and text made XML-safe."""
    for el in root.iter():
        el.attrib = {xml_text(k): xml_text(v) for k, v in el.attrib.items()}
        if el.text is not None:
            el.text = xml_text(el.text)
        if el.tail is not None:
            el.tail = xml_text(el.tail)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
