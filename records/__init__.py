"""Durable trial records: the record file format, its writer and reader, the SQLite store, exports.

- :mod:`records.blockfile`: the append-only, checksummed, compressed block file of one trial;
- :mod:`records.recorder`: the cell-side writer (the tick appends; a thread writes);
- :mod:`records.reader`: reading a record back (whole, or block by block for exports);
- :mod:`records.store`: the embedded SQLite database (operators, trials, tags, datasets);
- :mod:`records.export`: a trial or a dataset to Parquet, CSV and MCAP, to files or streamed;
- :mod:`records.mcap_messages`: the MCAP channels of a record's columns (schemas, message layouts).

Nothing here knows of the server, the wire or the page.
"""
