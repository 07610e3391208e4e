"""Error bodies and the fixed error strings the server answers with.

Every 4xx / 5xx answer of the API has the body :class:`ErrorDetail`: one sentence in
``detail`` (one of the constants below, which tests and clients may compare with) and, where
there is more than one thing wrong (a bundle that fails validation, a request body with
several bad fields), one entry per problem in ``problems``.
"""

from __future__ import annotations

from pydantic import BaseModel, Field


class ErrorDetail(BaseModel):
    """Body of every error answer."""

    detail: str = Field(description="What is wrong, in one sentence.")
    problems: list[str] = Field(
        default_factory=list, description="Each problem found, one per entry (may be empty)."
    )


# Authentication (401).
MISSING_API_KEY = "Missing API key"
INVALID_API_KEY = "Invalid API key"

# Unknown or foreign ids (404). Another key's resource answers the same as an unknown id.
JOB_NOT_FOUND = "Job not found"
SEQUENCE_NOT_FOUND = "Sequence not found"
CALIBRATION_NOT_FOUND = "Calibration not found"
TEMPLATE_NOT_FOUND = "Template not found"
RESULT_NOT_FOUND = "Result not found"

# Uploads: sizes (413), archives and multipart bodies of bare files (400).
UPLOAD_TOO_LARGE = "Upload too large"
ARCHIVE_TOO_LARGE = "Archive too large when unpacked"
BAD_ARCHIVE = "Not a valid zip archive"
UNSAFE_ARCHIVE = "Unsafe archive entries"
EMPTY_UPLOAD = "Empty upload"
BAD_MULTIPART = "Not a valid multipart/form-data body"
BAD_FILE_NAMES = "Uploaded file names that are not bundle paths"
INCOMPLETE_UPLOAD = "Upload ended before Content-Length bytes arrived"
REQUEST_TOO_LARGE = "Request body too large"

# Content that arrived whole but cannot be used (422).
INVALID_BUNDLE = "Invalid sequence bundle"
INVALID_CALIBRATION = "Invalid calibration"
INVALID_TEMPLATE = "Invalid template"
NO_CALIBRATION = "No calibration: the sequence has none and the job names none"
BUNDLE_CALIBRATION_MISMATCH = "Sequence and calibration do not match"
REQUEST_VALIDATION = "Request validation failed"
UNSUPPORTED_FORMAT = "Unsupported calibration format"

# State conflicts (409).
JOB_ALREADY_FINISHED = "Job already finished"
JOB_NOT_FINISHED = "Job not finished: cancel it before deleting it"
RESOURCE_IN_USE = "Resource is used by a job that has not finished"

# Service (503).
QUEUE_UNAVAILABLE = "Job queue unavailable"
