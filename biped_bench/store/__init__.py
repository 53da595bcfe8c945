"""The storage layer: run folders and their locks (:mod:`.runs`), the trust gate for pickles
(:mod:`.trust`), safe reading and atomic writing of files (:mod:`.io`), and where things go
(:mod:`.paths`)."""
