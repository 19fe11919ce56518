"""Recording: the only room that writes or reads SQL. The trials' and the participants' tables,
the live loops' recorder with its writer process, read-only access, the Parquet export, and
the backup and check of a database (`pbsc db`).

May import: controller/ (metrics of an ended trial, paths) and app/loop/ (the sample's layout).
Nothing outside this room imports sqlite3.
"""
