"""The ``highwayllm`` command: the composition root that joins every part's sub-commands.

It is the one module that may name every package (``client``, ``sim``, ``service``,
``training``); it names them as strings and imports each only to register its commands.
"""
