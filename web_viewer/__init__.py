"""The live twin in the browser (filled by a later issue)."""
