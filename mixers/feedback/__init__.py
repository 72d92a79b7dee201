"""Feedback laws: measured body rates and a rate command -> desired body moment.

Every law implements :class:`~mixers.feedback.base.FeedbackLaw`; a new law is a new module here and
one line in :data:`~mixers.feedback.registry.FEEDBACK_LAWS`, never a branch in an old one. Build one
by name with :func:`~mixers.feedback.registry.build_feedback`.
"""

from .ardupilot_rate import ArduPilotRateFeedback
from .base import FeedbackLaw
from .indi import IndiFeedback
from .indi_on_demand import IndiOnDemandFeedback
from .px4_rate import Px4RateFeedback
from .reference_model import ReferenceModelFeedback
from .registry import DEFAULT_FEEDBACK, FEEDBACK_LAWS, FeedbackEntry, FeedbackRequest, build_feedback

__all__ = ["DEFAULT_FEEDBACK", "FEEDBACK_LAWS", "ArduPilotRateFeedback", "FeedbackEntry", "FeedbackLaw",
           "FeedbackRequest", "IndiFeedback", "IndiOnDemandFeedback", "Px4RateFeedback", "ReferenceModelFeedback",
           "build_feedback"]
