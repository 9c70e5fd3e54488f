from drotrack_annotate.cli import main

main()
