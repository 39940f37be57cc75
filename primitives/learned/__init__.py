"""The learned models of the image-only pipeline, in plain torch, and their inference.

- :mod:`.checkpoint`: saving and loading a model with its configuration and provenance;
- :mod:`.segmenter`: depth-only instance segmentation;
- :mod:`.recognizer`: the Siamese target recognizer (colour mask crops against the
  target's reference views);
- :mod:`.gqcnn`: grasp-quality networks for the parallel jaw and the suction cup, and the
  cross-entropy-method policies that plan with them.

Data generation and training live in ``bt_search.learning``; these modules only define
the networks and run them. torch is imported by these modules alone, on first use.
"""
