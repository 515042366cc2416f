"""TEMPORARY stand-ins for subsystems that have not landed yet.

Every module here mimics, with the smallest plausible behaviour, the contract of
a part another engineer is building (see ``app.parts``, which picks the real
part whenever it can be imported and records each stand-in still in use, so
the demo and the operator window can say so).  Delete a module here once its
real part has landed and ``app.parts`` no longer refers to it.
"""
