"""The one exception type of :mod:`msg_adapters`."""


class MessageError(ValueError):
    """
    A message, array or stamp that cannot be converted.

    The text names the message type and the field, then the problem, e.g.
    ``Float64MultiArray.data: expected 4 values, got 3`` or
    ``Twist.angular.z: not finite (nan)``.

    Parameters
    ----------
    field : str
        The message type and field, e.g. ``'Twist.angular.z'`` or ``'JointState.name'``.
    problem : str
        What is wrong with it, e.g. ``'not finite (nan)'``.

    """

    def __init__(self, field: str, problem: str):
        """Keep ``field`` and ``problem`` as attributes; the text is ``'field: problem'``."""
        self.field = field
        self.problem = problem
        super().__init__(f'{field}: {problem}')
