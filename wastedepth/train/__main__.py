"""``python -m wastedepth.train``: train the bundled detector (see ``wastedepth.train.train``)."""

from wastedepth.train.train import main

main()
