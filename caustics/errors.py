"""Bad input: the CLI prints the message on one line and exits with status 2."""


class InputError(ValueError):
    """Anything the user supplied that cannot be used (scene, option, file)."""


def load_toml(path, label: str, error: type[InputError] = InputError) -> dict:
    """A TOML file as a dict; an unreadable or malformed file is ``error`` with a one-line message."""
    import tomllib
    from pathlib import Path
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise error(f"{label} '{path}': {e.strerror or e}")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise error(f"{label} '{path}': malformed TOML: {e}")
