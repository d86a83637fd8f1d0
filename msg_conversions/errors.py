"""The one exception of this package."""


class ConversionError(ValueError):
    """A message cannot be converted; the message names the field and the bad value."""
