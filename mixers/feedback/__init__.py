"""Feedback laws: measured body rates and a rate command -> desired body moment.

Every law implements :class:`~mixers.feedback.base.FeedbackLaw`; a new law is a new module here and
one line in :data:`~mixers.feedback.registry.FEEDBACK_LAWS`, never a branch in an old one.
"""

from .base import FeedbackLaw
from .reference_model import ReferenceModelFeedback

__all__ = ["FeedbackLaw", "ReferenceModelFeedback"]
