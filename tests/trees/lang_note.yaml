name: lang_note
description: A user leaf that keeps a note on the blackboard (tests/test_episodes.py).
imports: [lang_note_leaves]
root: lang_keep_note
