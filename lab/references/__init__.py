"""Hand-written controllers used only as timing references for the toolkit's own: a plain RTI of the same QP
(:mod:`~lab.references.plain_rti`) and a plain fatrop OCP of the same NLP (:mod:`~lab.references.plain_fatrop`)."""
