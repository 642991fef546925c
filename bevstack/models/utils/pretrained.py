"""Loading a local pretrained checkpoint into a module, with a report of what did not fit."""


def load_pretrained(*args, **kwargs):
    raise NotImplementedError('load_pretrained: not built yet (model area, in progress)')
