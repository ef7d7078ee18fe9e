-- The name of the cluster whose nodes share this database (`serve --cluster` without
-- --cluster-name): its NATS stream, buckets and subjects. Set once, by the first node to start,
-- so that every node of the database agrees and another database never shares them.
CREATE TABLE cluster_name (
    id   INTEGER PRIMARY KEY CHECK (id = 1),
    name TEXT NOT NULL
);
