"""MkDocs hook: the config reference pages are generated from eleg's schema at build time
(`<!-- config-keys -->`, `<!-- hardware-keys -->` and `<!-- samples-columns -->` become
tables), so that they cannot drift
from what eleg accepts."""

from pathlib import Path

from eleg_cli.config.reference import config_keys, hardware_keys, markdown_table
from eleg_cli.store.columns_reference import samples_columns_table

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def on_page_markdown(markdown: str, page, config, files) -> str:
    if "<!-- config-keys -->" in markdown:
        markdown = markdown.replace("<!-- config-keys -->", markdown_table(config_keys(CONFIGS)))
    if "<!-- hardware-keys -->" in markdown:
        markdown = markdown.replace(
            "<!-- hardware-keys -->", markdown_table(hardware_keys(CONFIGS))
        )
    if "<!-- samples-columns -->" in markdown:
        markdown = markdown.replace("<!-- samples-columns -->", samples_columns_table())
    return markdown
