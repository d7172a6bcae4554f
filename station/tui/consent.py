"""The subject's consent, stored with the subject in the database (the session's manifest has
no place for it): given, its scope and when."""
from __future__ import annotations

from datetime import datetime

__all__ = ["record_consent", "CONSENT_SCOPE"]

#: What the subject consents to (the text of the subject screen's check box).
CONSENT_SCOPE = "enrollment: capture and storage of fingerprints"


def record_consent(database, pseudonym: str, at: datetime, scope: str = CONSENT_SCOPE) -> int:
    """Mark ``pseudonym``'s consent (creating the subject row if needed); returns its id."""
    from sqlalchemy import select

    from db.models import Subject

    with database.session() as s:
        subject = s.scalar(select(Subject).where(Subject.pseudonym == pseudonym))
        if subject is None:
            subject = Subject(pseudonym=pseudonym)
            s.add(subject)
        subject.consent = True
        subject.consent_scope = scope
        subject.consent_at = at
        s.flush()
        return subject.id
