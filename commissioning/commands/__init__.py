"""One module per ``commission`` command, each a thin layer over the library (:mod:`commissioning.api`).

- :mod:`.run`: :func:`commissioning.api.commission` with the operator's options;
- :mod:`.analyze`: :func:`commissioning.api.analyze`, offline, on a recorded trace;
- :mod:`.apply`: :func:`commissioning.api.apply`, an earlier result written into a drive.

Each turns :class:`commissioning.config.Settings` into the library's arguments, prints the report
(``_common.Console``) and asks before writing; errors name the command line's options.
``_common`` holds what the library and the commands share: opening the drive, the report,
writing and verifying.
"""
