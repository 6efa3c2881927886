"""One module per job kind family; each registers with @job_kind."""
