"""The one exception type that user-facing code raises for bad input.

The command line turns a :class:`JaxplanError` into a single line on stderr,
``jaxplan: error: <message>``, and exit code 2. Library callers can catch it
like any ``ValueError``.
"""


class JaxplanError(ValueError):
    """Bad input or an impossible request, described in one line."""

    exit_code = 2
