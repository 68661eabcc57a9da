"""TeaMatch: the training-only teachability regulariser (docs/teamatch.md), on top of the teacher.

It reads only the outputs the teacher declares (``MATR.OUTPUTS``) and the sample's ground truth;
the teacher never imports it. Exported checkpoints hold only teacher parameters.
"""
