"""Results of BO runs: the crash-safe trial journal (``journal``) and the report of result tables
as figures and Markdown (``report``)."""
