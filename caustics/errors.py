"""Bad input: the CLI prints the message on one line and exits with status 2."""


class InputError(ValueError):
    """Anything the user supplied that cannot be used (scene, option, file)."""


def read_input_text(path, label: str, error: type[InputError] = InputError) -> str:
    """The text of a user's input file (UTF-8); a missing, special or undecodable file is ``error``.

    Only regular files are read: a FIFO would block forever and a device never ends.
    """
    import os
    import stat
    from pathlib import Path
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as e:
        raise error(f"{label} '{path}': {e.strerror or e}")
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{label} '{path}': is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        from .outputs import file_kind
        raise error(f"{label} '{path}': is {file_kind(path)}, not a regular file")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise error(f"{label} '{path}': {e.strerror or e}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise error(f"{label} '{path}': not UTF-8 text (byte 0x{data[e.start]:02x} on line {line}); "
                    "save it as UTF-8")


def load_toml(path, label: str, error: type[InputError] = InputError) -> dict:
    """A TOML file as a dict; an unreadable or malformed file is ``error`` with a one-line message."""
    import tomllib
    text = read_input_text(path, label, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise error(f"{label} '{path}': malformed TOML: {e}")
