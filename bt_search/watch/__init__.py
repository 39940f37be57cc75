"""Watching searches: pictures of the bin (``pictures``); traces and replays come here too."""
