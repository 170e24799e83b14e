"""The one exception type that user-facing code raises for bad input, and the one warning function.

The command line turns a :class:`JaxplanError` into a single line on stderr,
``jaxplan: error: <message>``, and exit code 2. Library callers can catch it
like any ``ValueError``. Every warning a command prints goes through :func:`warn`:
one line ``jaxplan: warning: <message>`` on stderr (while a command runs,
:func:`jaxplan.cli.main.main` sends Python's ``warnings`` of the libraries through it too).
"""


class JaxplanError(ValueError):
    """Bad input or an impossible request, described in one line."""

    exit_code = 2


def read_user_text(path, what: str, not_text: str) -> str:
    """The text of a user's input file, or one :class:`JaxplanError` line.

    ``what`` names the file in messages (``"TCP file"``); ``not_text`` completes the message for a
    binary file (``"TCP file x.bin " + not_text``).
    """
    from pathlib import Path

    p = Path(path)
    try:
        return p.read_text()
    except OSError as exc:
        raise JaxplanError(f"cannot read {what} {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise JaxplanError(f"{what} {p} {not_text}") from None


def warn(message) -> None:
    """Print one warning line, ``jaxplan: warning: <message>``, on stderr (whitespace and newlines folded)."""
    import sys

    text = " ".join(str(message).split())
    if text.startswith("jaxplan: warning: "):
        text = text[len("jaxplan: warning: "):]
    print(f"jaxplan: warning: {text}", file=sys.stderr)
