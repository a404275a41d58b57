"""Starting what a condition runs on: node processes and whole graphs (``tissue-graph``), kept
sessions of them, the loop in one process, and two hosts as network namespaces."""
