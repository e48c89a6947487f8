"""One module per ``commission`` command, each a thin layer over the library (:mod:`commissioning.api`).

- :mod:`.run`: :func:`commissioning.api.commission` with the operator's options;
- :mod:`.analyze`: :func:`commissioning.api.analyze`, offline, on a recorded trace;
- :mod:`.apply`: :func:`commissioning.api.apply`, an earlier result written into a drive.

Each turns :class:`commissioning.config.Settings` into the library's arguments, prints the report
(``_common.Console``) and asks before writing; errors name the command line's options.
What the library and the commands share lives by concept: :mod:`.connect` (opening the drive,
real or simulated), :mod:`.report` (the lines printed), :mod:`.write` (asking, writing,
verifying, putting back), ``_common`` (the console and the output folder).
"""
