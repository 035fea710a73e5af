"""Wing ``io``: run folders on disk, written so that nothing half-written is left.

Owns atomic writes (``atomic``: temp file, then rename), torch's ``.pt`` format written
without torch (``ptfile``: params.pt of a command that never needed torch) and run folders
(``runfolder``: the lock, the INCOMPLETE marker, weights-only loads, the format key).
Imports no other wing (it knows no config schema: the ``fit`` wing hands in its parser
where one is needed).
"""
