"""Replaying a bag: live onto DDS (``live``), re-estimated offline into a new bag
(``offline``), and the ``tissue-replay`` command (``cli``)."""
