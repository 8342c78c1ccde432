"""Bad input: the CLI prints the message on one line and exits with status 2."""


class InputError(ValueError):
    """Anything the user supplied that cannot be used (scene, option, file)."""
