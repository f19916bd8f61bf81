"""MCAP record I/O for rosbag2 bags: find and open files, read their records, write, recover, metadata.

Nothing here decodes a message: payloads leave as :class:`~.records.RawMessages` (CDR bytes in arrays).
"""
