"""What crosses the link: key expressions (:mod:`.keys`) and typed binary messages (:mod:`.messages`)."""
