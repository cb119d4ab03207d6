"""Active touch: ``palpate explore`` (issue 24, item 4; docs/mapping.md)."""
