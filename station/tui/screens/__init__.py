"""The station's screens: start, subject, capture, processing, results, summary, help, modals."""
