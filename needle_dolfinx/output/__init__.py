"""Results folders: the one guard every command passes (:mod:`.guard`: ours or foreign, the
lock, files replaced without following a link) and the folder of a run (:mod:`.folder`).
"""
from needle_dolfinx.output.folder import INFO_INTERVAL, SEPARATION, ResultsFolder, RunInfo
from needle_dolfinx.output.guard import (FIELDS_WORK, FILES, LOCK, RECORDS, FolderClaim, OutputError, agree,
                                         agreed, check_out_dir, claim, create_stream, free_name, is_ours,
                                         marker, now, replacing, versions, write_file)

__all__ = ["INFO_INTERVAL", "SEPARATION", "ResultsFolder", "RunInfo", "FIELDS_WORK", "FILES", "LOCK", "RECORDS",
           "FolderClaim", "OutputError", "agree", "agreed", "check_out_dir", "claim", "create_stream",
           "free_name", "is_ours", "marker", "now", "replacing", "versions", "write_file"]
