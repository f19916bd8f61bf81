"""Message decoding: CDR layouts, schemas and the typestore, and the decoders of whole topics to arrays.

Nothing here opens a file: decoders take :class:`~delay_control.bag.storage.records.RawMessages`.
"""
