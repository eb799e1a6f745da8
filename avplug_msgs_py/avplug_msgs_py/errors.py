"""The one exception type every decode in this package raises."""


class MessageDecodeError(ValueError):
    """A message could not be decoded: the text names the field, what was expected and what came."""
