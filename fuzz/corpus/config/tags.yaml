!!map { version: !!int 1, jobs: !!seq [] }
