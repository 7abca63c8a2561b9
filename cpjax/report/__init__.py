"""Study reports: one HTML page per results folder, linking its images or, with
``embed``, self-contained (:func:`cpjax.report.html.write_report`), the per-episode
records a study saves for it (:mod:`cpjax.report.record`), and a headless-Chromium check
of a page (:mod:`cpjax.report.browser`)."""
