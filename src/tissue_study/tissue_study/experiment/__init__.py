"""The experiment: every condition of the study through the graph, its record, the report
(``tissue-experiment``)."""
