"""User-facing link errors: each carries a one-line message a CLI prints as it is."""


class LinkError(Exception):
    """A link could not be set up or used (bad URL, missing or busy port, bad key file)."""
